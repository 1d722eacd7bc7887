"""The paper's method: attention confined to the graph, permutation equivariance, GRU states,
ablations, any N."""

import contextlib
import os
import runpy

import numpy as np
import pytest
import torch

from conftest import (ROOT, TINY, assert_each_transition_keeps_the_step_before,
                      assert_targets_start_from_the_stored_next_states, only_run_dir, read_json,
                      run_for_globals, short_training_score)
from env_wargame import WargameEnv

# definitions only
gt = runpy.run_path(str(ROOT / "graph_transformer_maddpg.py"), run_name="gt_module")
OBS, ACT, HIDDEN, TAPS, HEADS = WargameEnv().obs_dim, 3, gt["Args"].hidden_dim, 3, gt["Args"].heads
SIZES = (OBS, ACT, HIDDEN, TAPS, HEADS)


def random_world(batch, n, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1, 1, (batch, n, 3)).astype(np.float32)
    adj = np.linalg.norm(pos[:, :, None, :2] - pos[:, None, :, :2], axis=-1) < 1.0
    adj[:, np.arange(n), np.arange(n)] = False
    return torch.randn(batch, n, OBS, generator=torch.Generator().manual_seed(seed)), adj, pos


def test_attention_weights_sum_to_one_over_neighbours_and_self_only():
    torch.manual_seed(0)
    layer = gt["GraphAttention"](OBS, HIDDEN, HEADS)
    obs, adj, pos = random_world(8, 6)
    adj[:, 4, :] = adj[:, :, 4] = False  # UAV 4 is isolated
    graph = gt["make_graph"](adj, pos, "cpu")
    out = layer(obs, graph)
    weights, _ = layer.attention(obs, graph)  # [batch, i, j, heads]
    assert torch.isfinite(out).all()
    assert torch.allclose(weights.sum(dim=2), torch.ones(8, 6, HEADS), atol=1e-6)
    allowed = torch.as_tensor(adj) | torch.eye(6, dtype=torch.bool)
    assert torch.all(weights[~allowed] == 0)
    # an isolated UAV attends to itself alone
    assert torch.allclose(weights[:, 4, 4], torch.ones(8, HEADS))


def test_edge_features_are_offsets_and_distances():
    pos = np.array([[[0.0, 0.0, 0.1], [0.3, 0.4, 0.5]]], dtype=np.float32)
    graph = gt["make_graph"](np.zeros((1, 2, 2), dtype=bool), pos, "cpu")
    assert torch.allclose(graph["edges"][0, 0, 1], torch.tensor([0.3, 0.4, 0.4, 0.41**0.5]),
                          atol=1e-6)
    assert torch.all(graph["mask"][0] == torch.eye(2, dtype=torch.bool))


@pytest.mark.parametrize("transformer", [True, False])
def test_actor_and_critic_are_permutation_equivariant(transformer):
    torch.manual_seed(0)
    actor, critic = gt["Actor"](*SIZES, transformer), gt["Critic"](*SIZES, transformer)
    obs, adj, pos = random_world(4, 5, seed=1)
    h, actions = torch.randn(4, 5, HIDDEN), torch.rand(4, 5, ACT)
    perm = torch.randperm(5)
    graph = gt["make_graph"](adj, pos, "cpu")
    graph_perm = gt["make_graph"](adj[:, perm][:, :, perm], pos[:, perm], "cpu")
    a, _, h_next = actor(obs, graph, h)
    a_perm, _, h_next_perm = actor(obs[:, perm], graph_perm, h[:, perm])
    assert torch.allclose(a[:, perm], a_perm, atol=1e-5) and torch.allclose(h_next[:, perm],
                                                                            h_next_perm, atol=1e-5)
    q, _ = critic(obs, actions, torch.as_tensor(pos), h)
    q_perm, _ = critic(obs[:, perm], actions[:, perm], torch.as_tensor(pos[:, perm]), h[:, perm])
    assert torch.allclose(q[:, perm], q_perm, atol=1e-5)


@pytest.mark.parametrize("transformer", [True, False])
def test_eq8_rows_give_the_q_i_and_gradient_of_the_loop_over_agents(transformer):
    """q_own_action runs N graphs per sample, and the GRU and head at node i of row i only: it must
    give the loop over i of a critic call on the joint action with a_i new, the same values and the
    same gradient to a_i.
    """
    torch.manual_seed(0)
    critic = gt["Critic"](*SIZES, transformer)
    obs, _, pos = random_world(5, 4)
    pos, h, stored = torch.as_tensor(pos), torch.randn(5, 4, HIDDEN), torch.rand(5, 4, ACT)
    new = torch.rand(5, 4, ACT, requires_grad=True)
    rows, _ = critic.q_own_action(obs, stored, new, pos, h)
    (grad_rows,) = torch.autograd.grad(rows.sum(), new)
    loop = []
    for i in range(4):
        joint = torch.cat([stored[:, :i], new[:, i : i + 1], stored[:, i + 1 :]], dim=1)
        loop.append(critic(obs, joint, pos, h)[0][:, i])
    (grad_loop,) = torch.autograd.grad(torch.stack(loop, dim=1).sum(), new)
    assert torch.allclose(rows, torch.stack(loop, dim=1), atol=1e-5)
    assert torch.allclose(grad_rows, grad_loop, atol=1e-5)


def test_isolated_uav_acts_finitely_and_the_same_weights_serve_any_n():
    torch.manual_seed(0)
    actor = gt["Actor"](*SIZES)
    for n in (1, 3, 9):
        obs, _, pos = random_world(2, n)
        alone = gt["make_graph"](np.zeros((2, n, n), dtype=bool), pos, "cpu")
        actions = actor(obs, alone, torch.zeros(2, n, HIDDEN))[0]
        assert actions.shape == (2, n, ACT) and torch.isfinite(actions).all()


def test_no_rnn_ignores_the_state():
    torch.manual_seed(0)
    actor, critic = gt["Actor"](*SIZES, True, False), gt["Critic"](*SIZES, True, False)
    obs, adj, pos = random_world(3, 3)
    graph, actions, h = (gt["make_graph"](adj, pos, "cpu"), torch.rand(3, 3, ACT),
                         torch.randn(3, 3, HIDDEN))
    assert torch.equal(actor(obs, graph, torch.zeros_like(h))[0], actor(obs, graph, h)[0])
    pos = torch.as_tensor(pos)
    assert torch.equal(critic(obs, actions, pos, torch.zeros_like(h))[0],
                       critic(obs, actions, pos, h)[0])


def test_the_critic_still_tells_actions_apart_when_its_gru_saturates():
    """A GRU state is tanh-bounded: with Q of order -36 here it saturates, and Q would stop reading
    the actions."""
    torch.manual_seed(0)
    critic = gt["Critic"](*SIZES)
    # gates z -> 0 and candidate n -> 1: the next state is 1 whatever the input
    with torch.no_grad():
        critic.gru.bias_ih[HIDDEN : 2 * HIDDEN] = -50.0
        critic.gru.bias_ih[2 * HIDDEN :] = 50.0
    obs, _, pos = random_world(4, 3)
    actions = torch.rand(4, 3, ACT, requires_grad=True)
    q, state = critic(obs, actions, torch.as_tensor(pos), torch.zeros(4, 3, HIDDEN))
    q.sum().backward()
    assert torch.allclose(state, torch.ones_like(state)) and actions.grad.abs().sum() > 1e-2


@pytest.fixture(scope="module", params=[1, 4], ids=["targets every step", "every 4 steps"])
def finished(request, tmp_path_factory):
    """A tiny run on the default world and on one where memory matters (--target-report-every)."""
    out = tmp_path_factory.mktemp("gt")
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        return run_for_globals("graph_transformer_maddpg", *TINY, "--target-report-every",
                               str(request.param), "--output-dir", str(out))


def test_states_reset_at_every_episode_start_and_carry_within(finished):
    buffer, args, filled = finished["buffer"], finished["args"], finished["buffer_filled"]
    step_in_episode = (np.arange(filled) // args.num_envs) % args.max_steps
    for key in ("actor_h", "critic_h"):
        assert np.all(buffer[key][:filled][step_in_episode == 0] == 0), key
        assert np.all(np.abs(buffer[key][:filled][step_in_episode > 0]).sum(axis=(1, 2)) > 0), key
    assert buffer["pos"].shape == (args.buffer_size, 3, 3) and buffer["adj"].dtype == bool


def test_each_transition_keeps_the_step_before_for_the_actors_second_step(finished):
    assert_each_transition_keeps_the_step_before(finished, ["obs", "adj", "pos", "actor_h"])


def test_targets_start_from_the_stored_next_states(finished):
    assert_targets_start_from_the_stored_next_states(finished)


@pytest.mark.parametrize(
    "flag, filter_in, carry_state",
    [("--no-actor-transformer", "actor", True),
     ("--no-critic-transformer", "critic", True),
     ("--no-rnn", None, False)],
)
def test_ablation_flags_build_the_row_they_name_and_train(flag, filter_in, carry_state, tmp_path):
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        run = run_for_globals("graph_transformer_maddpg", *TINY, flag,
                              "--output-dir", str(tmp_path))
    for name in ("actor", "critic"):
        # the run's own classes
        layer = run["GraphFilter"] if name == filter_in else run["GraphAttention"]
        assert isinstance(run[name].embed, layer) and isinstance(run[name].core, layer), name
        assert run[name].carry_state == carry_state, name
    assert run["update_rounds"] > 0
    assert read_json(os.path.join(only_run_dir(tmp_path), "eval.json"))["episodes"] == 4


def test_short_training_beats_random_clearly(short_trainings):
    """SHORT_TRAINING (seed 1, with its rounds of 64 transitions every 10 env steps) must clear
    random (0) and standing still (0.03) by far: its scores on seeds 1-5 here are
    results/lab.json's (docs/lab-answers.md, exercise 3)."""
    assert short_training_score(short_trainings, "graph_transformer_maddpg") > 0.2

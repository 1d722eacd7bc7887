"""Graph MADDPG's invariants: shared weights, permutation equivariance, isolated UAVs, any number of
UAVs."""

import contextlib
import os
import runpy

import numpy as np
import pytest
import torch

from conftest import ROOT, TINY, only_run_dir, read_json, run_for_globals, short_training_score
from env_wargame import WargameEnv

# definitions only
graph = runpy.run_path(str(ROOT / "graph_maddpg.py"), run_name="graph_maddpg_module")
OBS, ACT, HIDDEN, TAPS = WargameEnv().obs_dim, 3, 16, 3


def networks(seed=0):
    torch.manual_seed(seed)
    return graph["Actor"](OBS, ACT, HIDDEN, TAPS), graph["Critic"](OBS, ACT, HIDDEN, TAPS)


def random_graph(batch, n, seed=0):
    adj = np.random.default_rng(seed).random((batch, n, n)) < 0.5
    adj = adj | adj.transpose(0, 2, 1)
    adj[:, np.arange(n), np.arange(n)] = False
    return adj


def test_normalized_adjacency_averages_neighbours_and_leaves_isolated_rows_zero():
    adj = random_graph(4, 5)
    adj[:, 2, :] = adj[:, :, 2] = False  # UAV 2 is isolated
    S = graph["normalized_adjacency"](adj, "cpu")
    row_sums = S.sum(dim=-1)
    assert torch.isfinite(S).all()
    assert torch.all(row_sums[:, 2] == 0)
    connected = torch.as_tensor(adj.any(axis=-1))
    assert torch.allclose(row_sums[connected], torch.ones(int(connected.sum())))


@pytest.mark.parametrize("n", [3, 9])
def test_actor_and_critic_are_permutation_equivariant(n):
    actor, critic = networks()
    obs, actions = torch.randn(4, n, OBS), torch.rand(4, n, ACT) * 2 - 1
    adj = random_graph(4, n, seed=n)
    perm = torch.randperm(n)
    S = graph["normalized_adjacency"](adj, "cpu")
    S_perm = graph["normalized_adjacency"](adj[:, perm][:, :, perm], "cpu")
    assert torch.allclose(actor(obs, S)[0][:, perm], actor(obs[:, perm], S_perm)[0], atol=1e-5)
    assert torch.allclose(critic(obs, actions)[:, perm], critic(obs[:, perm], actions[:, perm]),
                          atol=1e-5)


def test_isolated_uav_gets_a_finite_action_from_its_own_features():
    actor, _ = networks()
    obs = torch.randn(2, 3, OBS)
    no_edges = graph["normalized_adjacency"](np.zeros((2, 3, 3), dtype=bool), "cpu")
    actions = actor(obs, no_edges)[0]
    assert torch.isfinite(actions).all()
    changed = obs.clone()
    changed[:, 0] += 1.0
    assert not torch.allclose(actor(changed, no_edges)[0][:, 0], actions[:, 0])  # tap 0 still acts
    # and nothing else reaches the others
    assert torch.equal(actor(changed, no_edges)[0][:, 1:], actions[:, 1:])


def test_same_weights_act_for_3_and_9_uavs():
    actor, critic = networks()
    for n in (3, 9):
        obs = torch.randn(2, n, OBS)
        comm_graph = graph["normalized_adjacency"](random_graph(2, n), "cpu")
        assert actor(obs, comm_graph)[0].shape == (2, n, ACT)
        assert critic(obs, torch.rand(2, n, ACT)).shape == (2, n)


def test_eq8_rows_give_the_q_i_of_the_loop_over_agents():
    """q_own_action runs N graphs per sample: row i must give Q_i of a call with a_i new."""
    _, critic = networks()
    obs, stored, new = torch.randn(5, 4, OBS), torch.rand(5, 4, ACT), torch.rand(5, 4, ACT)
    rows = critic.q_own_action(obs, stored, new)
    for i in range(4):
        joint = torch.cat([stored[:, :i], new[:, i : i + 1], stored[:, i + 1 :]], dim=1)
        assert torch.allclose(rows[:, i], critic(obs, joint)[:, i], atol=1e-6)


def test_actor_gradient_of_q_i_comes_only_through_a_i():
    """Q_i's gradient reaches the shared actor only through UAV i's own action."""
    actor, critic = networks()
    obs, stored = torch.randn(6, 3, OBS), torch.rand(6, 3, ACT) * 2 - 1
    new_actions = actor(obs, graph["normalized_adjacency"](random_graph(6, 3), "cpu"))[0]
    new_actions.retain_grad()
    critic.q_own_action(obs, stored, new_actions)[:, 1].sum().backward()
    assert torch.all(new_actions.grad[:, [0, 2]] == 0) and new_actions.grad[:, 1].abs().sum() > 0


def test_trains_directly_on_six_uavs(tmp_path):
    """The same network trains on 6 UAVs: the buffer holds 6-node graphs, update rounds ran with
    finite losses, and the evaluation is on 6."""
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        run = run_for_globals("graph_maddpg", *TINY, "--num-agents", "6",
                              "--output-dir", str(tmp_path))
    assert run["buffer"]["adj"].shape[1:] == (6, 6) and run["buffer"]["adj"][: 16 * 25].any()
    assert run["update_rounds"] > 0
    assert all(torch.isfinite(loss) for loss in (run["critic_loss"], run["actor_loss"]))
    assert read_json(os.path.join(only_run_dir(tmp_path), "eval.json"))["num_agents"] == 6


def test_short_training_beats_random_clearly(short_trainings):
    """SHORT_TRAINING (seed 1) must clear random (0) and standing still (0.03) by far: its scores
    on seeds 1-5 here are results/lab.json's (docs/lab-answers.md, exercise 3)."""
    assert short_training_score(short_trainings, "graph_maddpg") > 0.06

"""R-MADDPG's invariants: recurrent states reset at each episode, stored with every transition,
ablations work."""

import contextlib
import os
import runpy

import numpy as np
import pytest
import torch

from conftest import (ROOT, TINY, assert_each_transition_keeps_the_step_before,
                      assert_targets_start_from_the_stored_next_states, run_for_globals)
from env_wargame import WargameEnv

rmaddpg = runpy.run_path(str(ROOT / "rmaddpg.py"), run_name="rmaddpg_module")  # definitions only
N, OBS, ACT, HIDDEN = 3, WargameEnv().obs_dim, 3, 16


@pytest.fixture(scope="module", params=[1, 4], ids=["targets every step", "every 4 steps"])
def finished(request, tmp_path_factory):
    """The globals of a tiny training run: its buffer holds every transition (TINY never wraps the
    ring); on the default world and on one where memory matters (--target-report-every)."""
    out = tmp_path_factory.mktemp("rmaddpg")
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        return run_for_globals("rmaddpg", *TINY, "--hidden-dim", str(HIDDEN),
                               "--target-report-every", str(request.param), "--output-dir",
                               str(out))


def test_stored_states_have_the_buffer_layout(finished):
    buffer, args = finished["buffer"], finished["args"]
    for key in ("actor_h", "critic_h", "next_actor_h", "next_critic_h"):
        assert buffer[key].shape == (args.buffer_size, N, HIDDEN)
        assert buffer[key].dtype == np.float32


def test_states_reset_to_zero_at_every_episode_start(finished):
    buffer, args = finished["buffer"], finished["args"]
    filled = finished["buffer_filled"]
    # the ring is written copy by copy
    step_in_episode = (np.arange(filled) // args.num_envs) % args.max_steps
    first, later = step_in_episode == 0, step_in_episode > 0
    for key in ("actor_h", "critic_h"):
        assert np.all(buffer[key][:filled][first] == 0), key
        # carried within the episode
        assert np.all(np.abs(buffer[key][:filled][later]).sum(axis=(1, 2)) > 0), key


def test_targets_start_from_the_stored_next_states(finished):
    assert_targets_start_from_the_stored_next_states(finished)


def test_stored_states_chain_through_the_episode(finished):
    """Before the first update the actor is still its initial self, so the stored states can be
    recomputed."""
    buffer, args = finished["buffer"], finished["args"]
    E = args.num_envs
    torch.manual_seed(args.seed)  # the script builds its actor first after seeding torch
    initial_actor = rmaddpg["Actor"](N, OBS, ACT, HIDDEN)
    # the first episode, long before learning_starts
    step = {t: slice(t * E, (t + 1) * E) for t in range(5)}
    h = torch.zeros(E, N, HIDDEN)
    for t in range(4):
        assert np.allclose(buffer["actor_h"][step[t]], h.numpy(), atol=1e-6)
        h = initial_actor(torch.as_tensor(buffer["obs"][step[t]]), h)[2].detach()
        assert np.allclose(buffer["next_actor_h"][step[t]], h.numpy(), atol=1e-6)


def test_each_transition_keeps_the_step_before_for_the_actors_second_step(finished):
    assert_each_transition_keeps_the_step_before(finished, ["obs", "actor_h"])


def test_policy_carries_its_state_and_starts_fresh():
    torch.manual_seed(0)
    actor = rmaddpg["Actor"](N, OBS, ACT, HIDDEN)
    obs = np.random.default_rng(0).standard_normal((2, N, OBS)).astype(np.float32)
    act = rmaddpg["make_policy"](actor, torch.device("cpu"))
    first, second = act(obs, None), act(obs, None)
    assert not np.allclose(first, second)  # same observation, different memory
    assert np.array_equal(rmaddpg["make_policy"](actor, torch.device("cpu"))(obs, None), first)


@pytest.mark.parametrize("network", ["Actor", "Critic"])
def test_no_rnn_ablation_ignores_the_state(network):
    torch.manual_seed(0)
    model = rmaddpg[network](N, OBS, ACT, HIDDEN, False)
    obs, actions = torch.randn(4, N, OBS), torch.rand(4, N, ACT)
    inputs = (obs,) if network == "Actor" else (obs, actions)
    zero, other = model(*inputs, torch.zeros(4, N, HIDDEN)), model(*inputs,
                                                                   torch.randn(4, N, HIDDEN))
    assert torch.equal(zero[0], other[0])
    recurrent = rmaddpg[network](N, OBS, ACT, HIDDEN, True)
    assert not torch.equal(recurrent(*inputs, torch.zeros(4, N, HIDDEN))[0],
                           recurrent(*inputs, torch.randn(4, N, HIDDEN))[0])


@pytest.mark.parametrize("flag, ablated", [("--no-actor-rnn", "actor"),
                                           ("--no-critic-rnn", "critic")])
def test_ablation_flags_zero_the_state_of_the_network_they_name(flag, ablated, tmp_path):
    """The trained networks of an ablation run: the one the flag names (and its target) ignores
    the state it is given, the other still reads its own."""
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        run = run_for_globals("rmaddpg", *TINY, flag, "--output-dir", str(tmp_path))
    assert run["update_rounds"] > 0
    obs, actions, width = torch.randn(4, N, OBS), torch.rand(4, N, ACT), run["args"].hidden_dim
    for name in ("actor", "critic", "target_actor", "target_critic"):
        network = run[name]
        inputs = (obs,) if name.endswith("actor") else (obs, actions)
        with torch.no_grad():
            zero = network(*inputs, torch.zeros(4, N, width))[0]
            other = network(*inputs, torch.randn(4, N, width))[0]
        assert network.core.carry_state == (name.removeprefix("target_") != ablated), name
        assert torch.equal(zero, other) == (name.removeprefix("target_") == ablated), name


def test_gru_cell_matches_torch_gru_cell():
    """AgentGRUCell is torch.nn.GRUCell per agent; check agent 1 against torch's own cell with its
    weights."""
    torch.manual_seed(0)
    cell = rmaddpg["AgentGRUCell"](N, 5, 4)
    reference = torch.nn.GRUCell(5, 4)
    with torch.no_grad():
        reference.weight_ih.copy_(cell.input_gates.weight[1].T)
        reference.bias_ih.copy_(cell.input_gates.bias[1])
        reference.weight_hh.copy_(cell.hidden_gates.weight[1].T)
        reference.bias_hh.copy_(cell.hidden_gates.bias[1])
    x, h = torch.randn(6, N, 5), torch.randn(6, N, 4)
    assert torch.allclose(cell(x, h)[:, 1], reference(x[:, 1], h[:, 1]), atol=1e-6)

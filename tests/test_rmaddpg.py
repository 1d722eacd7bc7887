"""R-MADDPG's invariants: the actor's recurrent state resets at each episode and is stored with
every transition, the critic is MADDPG's, the ablation works."""

import contextlib
import os
import runpy

import numpy as np
import pytest
import torch

from conftest import (ROOT, TINY, assert_targets_start_from_the_stored_next_states, run_for_globals,
                      short_training_score)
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
    for key in ("actor_h", "next_actor_h"):
        assert buffer[key].shape == (args.buffer_size, N, HIDDEN)
        assert buffer[key].dtype == np.float32
    assert not [key for key in buffer if "critic_h" in key or key.startswith("prev_")]


def test_states_reset_to_zero_at_every_episode_start(finished):
    buffer, args = finished["buffer"], finished["args"]
    filled = finished["buffer_filled"]
    # the ring is written copy by copy
    step_in_episode = (np.arange(filled) // args.num_envs) % args.max_steps
    first, later = step_in_episode == 0, step_in_episode > 0
    assert np.all(buffer["actor_h"][:filled][first] == 0)
    # carried within the episode
    assert np.all(np.abs(buffer["actor_h"][:filled][later]).sum(axis=(1, 2)) > 0)


def test_targets_start_from_the_stored_next_states(finished):
    assert_targets_start_from_the_stored_next_states(finished, nets=("actor",))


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


def test_the_critic_is_maddpgs_and_reads_no_state():
    """critic_obs hides nothing, so Q_i needs no memory: the critic is maddpg.py's, to the float."""
    maddpg = runpy.run_path(str(ROOT / "maddpg.py"), run_name="maddpg_module")
    torch.manual_seed(0)
    ours = rmaddpg["Critic"](N, OBS, ACT, HIDDEN)
    torch.manual_seed(0)
    theirs = maddpg["Critic"](N, OBS, ACT, HIDDEN)
    obs, actions = torch.randn(4, N, OBS), torch.rand(4, N, ACT)
    assert torch.equal(ours(obs, actions), theirs(obs, actions))


def test_policy_carries_its_state_and_starts_fresh():
    torch.manual_seed(0)
    actor = rmaddpg["Actor"](N, OBS, ACT, HIDDEN)
    obs = np.random.default_rng(0).standard_normal((2, N, OBS)).astype(np.float32)
    act = rmaddpg["make_policy"](actor, torch.device("cpu"))
    first, second = act(obs, None), act(obs, None)
    assert not np.allclose(first, second)  # same observation, different memory
    assert np.array_equal(rmaddpg["make_policy"](actor, torch.device("cpu"))(obs, None), first)


def test_no_rnn_ablation_ignores_the_state():
    torch.manual_seed(0)
    model = rmaddpg["Actor"](N, OBS, ACT, HIDDEN, False)
    obs = torch.randn(4, N, OBS)
    zero, other = model(obs, torch.zeros(4, N, HIDDEN)), model(obs, torch.randn(4, N, HIDDEN))
    assert torch.equal(zero[0], other[0])
    recurrent = rmaddpg["Actor"](N, OBS, ACT, HIDDEN, True)
    assert not torch.equal(recurrent(obs, torch.zeros(4, N, HIDDEN))[0],
                           recurrent(obs, torch.randn(4, N, HIDDEN))[0])


def test_the_ablation_flag_zeroes_the_state_of_the_trained_actors(tmp_path):
    """--no-actor-rnn: the trained actor and its target ignore the state they are given."""
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        run = run_for_globals("rmaddpg", *TINY, "--no-actor-rnn", "--output-dir", str(tmp_path))
    assert run["update_rounds"] > 0
    obs, width = torch.randn(4, N, OBS), run["args"].hidden_dim
    for name in ("actor", "target_actor"):
        with torch.no_grad():
            zero = run[name](obs, torch.zeros(4, N, width))[0]
            other = run[name](obs, torch.randn(4, N, width))[0]
        assert not any(mu_i.carry_state for mu_i in run[name].mu), name
        assert torch.equal(zero, other), name


def test_short_training_beats_random_clearly(short_trainings):
    """SHORT_TRAINING (seed 1) must clear random (0) and standing still (0.03) by far: its scores
    on seeds 1-5 here are results/lab.json's (docs/lab-answers.md, exercise 3)."""
    assert short_training_score(short_trainings, "rmaddpg") > 0.08

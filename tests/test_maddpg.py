"""MADDPG's invariants: decentralised actors, centralised critics, per-agent gradients, and that it
learns."""

import os
import runpy

import pytest
import torch

from conftest import ROOT, TINY, run_in_process, short_training_score
from env_wargame import WargameEnv

# definitions only, no training
maddpg = runpy.run_path(str(ROOT / "maddpg.py"), run_name="maddpg_module")
N, OBS, ACT = 3, WargameEnv().obs_dim, 3


def networks(seed=0):
    torch.manual_seed(seed)
    return maddpg["Actor"](N, OBS, ACT, 16), maddpg["Critic"](N, OBS, ACT, 16)


def test_actor_is_decentralised():
    actor, _ = networks()
    obs = torch.randn(5, N, OBS)
    changed = obs.clone()
    changed[:, 1] += 1.0  # only UAV 1 sees something new
    before, after = actor(obs)[0], actor(changed)[0]
    assert torch.equal(before[:, [0, 2]], after[:, [0, 2]])
    assert not torch.allclose(before[:, 1], after[:, 1])
    assert before.abs().max() <= 1.0 and before.shape == (5, N, ACT)


def test_agents_have_their_own_weights():
    actor, _ = networks()
    obs = torch.randn(5, 1, OBS).expand(5, N, OBS)  # the same observation for every UAV
    actions = actor(obs)[0]
    assert not torch.allclose(actions[:, 0], actions[:, 1])


def test_critic_is_centralised_with_one_q_per_agent():
    _, critic = networks()
    obs, actions = torch.randn(4, N, OBS), torch.rand(4, N, ACT) * 2 - 1
    q = critic(obs, actions)
    assert q.shape == (4, N)
    changed = actions.clone()
    changed[:, 2] = -changed[:, 2]  # UAV 2's action moves every agent's Q
    assert (critic(obs, changed) != q).all()
    # Eq. (8) with the stored actions for the new ones is the plain call
    assert torch.allclose(critic.q_own_action(obs, actions, actions), q)


def test_actor_gradient_of_q_i_reaches_only_actor_i():
    """The actor loss of agent i puts mu_i(o_i) into the joint action and keeps the others' stored
    actions."""
    actor, critic = networks()
    obs, stored = torch.randn(8, N, OBS), torch.rand(8, N, ACT) * 2 - 1
    new_actions, _ = actor(obs)
    q = critic.q_own_action(obs, stored, new_actions)
    for i in range(N):
        actor.zero_grad()
        q[:, i].mean().backward(retain_graph=True)
        for j, mu_j in enumerate(actor.mu):
            norm = torch.sqrt(sum(p.grad.pow(2).sum() for p in mu_j.parameters()))
            assert (norm > 0) if j == i else (norm == 0), (i, j)


def test_other_num_agents_checkpoint_is_refused(trained_run, tmp_path, capsys):
    checkpoint = os.path.join(trained_run("maddpg"), "model.pt")
    code = run_in_process("maddpg", "--eval-only", "--checkpoint", checkpoint, "--num-agents", "6",
                          "--output-dir", str(tmp_path))
    assert code == 2
    assert "was trained with 3 UAVs" in capsys.readouterr().err


def test_zero_shot_flag_is_refused(tmp_path, capsys):
    flags = [*TINY, "--eval-num-agents", "6", "--output-dir", str(tmp_path)]
    assert run_in_process("maddpg", *flags) == 2
    assert "cannot evaluate on other UAV counts" in capsys.readouterr().err


def test_short_training_beats_random_clearly(short_trainings):
    """SHORT_TRAINING (seed 1) must clear random (0) and standing still (0.03) by far: its scores
    on seeds 1-5 here are results/lab.json's (docs/lab-answers.md, exercise 3)."""
    assert short_training_score(short_trainings, "maddpg") > 0.1


def test_q_own_action_is_the_loop_of_eq_8_in_values_and_gradients():
    """Eq. (8): for each i, critic i of the joint action with a_i new and the others stored."""
    actor, critic = networks()
    obs, stored = torch.randn(6, N, OBS), torch.rand(6, N, ACT) * 2 - 1
    new = torch.rand(6, N, ACT, requires_grad=True)
    batched = critic.q_own_action(obs, stored, new)
    looped = []
    for i in range(N):
        joint = stored.clone()
        joint[:, i] = new[:, i]
        looped.append(critic(obs, joint)[:, i])
    looped = torch.stack(looped, 1)
    assert torch.allclose(batched, looped, atol=1e-6)
    (grad_batched,) = torch.autograd.grad(batched.sum(), new)
    (grad_looped,) = torch.autograd.grad(looped.sum(), new)
    assert torch.allclose(grad_batched, grad_looped, atol=1e-6)

"""MADDPG's invariants: decentralised actors, centralised critics, per-agent gradients, and that it
learns."""

import contextlib
import os
import runpy

import pytest
import torch

from conftest import ROOT, TINY, only_run_dir, read_json, run_in_process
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
        for param in actor.parameters():
            norms = param.grad.reshape(N, -1).norm(dim=1)
            assert norms[i] > 0 and torch.all(norms[torch.arange(N) != i] == 0)


def test_gradient_clip_is_per_agent():
    actor, _ = networks()
    for param in actor.parameters():
        param.grad = torch.ones_like(param)
        param.grad[0] *= 100.0  # agent 0 has a huge gradient, agents 1 and 2 a small one
        param.grad[1:] *= 1e-4
    small_before = [p.grad[1].clone() for p in actor.parameters()]
    maddpg["clip_grad_norm_per_agent_"](actor, 0.5)
    agent_0_norm = torch.sqrt(sum(p.grad[0].pow(2).sum() for p in actor.parameters()))
    assert agent_0_norm == pytest.approx(0.5, rel=1e-4)
    assert all(torch.equal(p.grad[1], b) for p, b in zip(actor.parameters(), small_before))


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


def test_short_training_beats_random_clearly(tmp_path):
    """About 30 s of CPU: 2,200 update rounds (4 per 100 env steps, to learn in fewer steps) must
    clear random (0) and standing still (0.03) by far; it scores 0.23 on this repo's machine."""
    flags = ["--total-episodes", "2400", "--learning-starts", "5000", "--update-every", "25",
             "--eval-episodes", "50", "--output-dir", str(tmp_path)]
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process("maddpg", *flags) == 0
    evaluation = read_json(os.path.join(only_run_dir(tmp_path), "eval.json"))
    assert evaluation["normalized_score"] > 0.15, evaluation

"""MADDPG's invariants: decentralised actors, centralised critics, per-agent gradients, and that it
learns."""

import copy
import os
import runpy

import pytest
import torch

from conftest import (ROOT, TINY, run_in_process, run_watching_the_critic_steps,
                      short_training_score)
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


def test_short_training_beats_random_clearly(short_trainings):
    """SHORT_TRAINING must clear random (0) and standing still (0.03) by far; it scores 0.23 on
    this repo's machine."""
    assert short_training_score(short_trainings, "maddpg") > 0.15


def test_agent_linear_is_a_loop_of_nn_linear_in_values_and_gradients():
    """The plain form of AgentLinear: agent i's rows through its own nn.Linear."""
    torch.manual_seed(0)
    layer = maddpg["AgentLinear"](N, 5, 4)
    plain = [torch.nn.Linear(5, 4) for _ in range(N)]
    with torch.no_grad():
        for i, linear in enumerate(plain):
            linear.weight.copy_(layer.weight[i].T)
            linear.bias.copy_(layer.bias[i])
    inputs = torch.randn(7, N, 5)
    batched, looped = layer(inputs), torch.stack([plain[i](inputs[:, i]) for i in range(N)], 1)
    assert torch.allclose(batched, looped, atol=1e-6)
    batched.pow(2).sum().backward()
    looped.pow(2).sum().backward()
    for i, linear in enumerate(plain):
        assert torch.allclose(layer.weight.grad[i], linear.weight.grad.T, atol=1e-5)
        assert torch.allclose(layer.bias.grad[i], linear.bias.grad, atol=1e-5)


def test_q_own_action_is_the_loop_of_eq_8_in_values_and_gradients():
    """Eq. (8)'s plain form: for each i, the joint action with a_i new and the others stored."""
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


def test_the_per_agent_clip_is_clip_grad_norm_of_each_agents_network():
    """The plain form: N networks, each clipped by nn.utils.clip_grad_norm_ on its own."""
    actor, _ = networks()
    torch.manual_seed(1)
    for param in actor.parameters():
        param.grad = torch.randn_like(param) * torch.tensor([10.0, 1e-3, 0.3]).view(
            -1, *[1] * (param.dim() - 1))  # agent 0 far above the clip, agent 1 far below
    plain = [[p.grad[i].clone() for p in actor.parameters()] for i in range(N)]
    for grads in plain:
        copies = [torch.nn.Parameter(torch.zeros_like(g)) for g in grads]
        for copy_, g in zip(copies, grads):
            copy_.grad = g
        torch.nn.utils.clip_grad_norm_(copies, 0.5)
    maddpg["clip_grad_norm_per_agent_"](actor, 0.5)
    for i in range(N):
        for param, expected in zip(actor.parameters(), plain[i]):
            assert torch.allclose(param.grad[i], expected, rtol=1e-5, atol=1e-8)


def test_the_td_target_and_the_critic_loss_of_the_last_round_by_hand(tmp_path, monkeypatch):
    """Eq. (7) and (6) recomputed from the last round's batch with the networks as they were at
    its critic step: y_i = r_i + gamma * (1 - d) * Q'_i(x', mu'(o'_1)..mu'(o'_N)) and
    L = sum_i mean_batch (Q_i(x, a) - y_i)^2, to float precision."""
    found, taken = run_watching_the_critic_steps("maddpg", monkeypatch, "--output-dir",
                                                 str(tmp_path))
    batch, gamma, last = found["batch"], found["args"].gamma, taken[-1]
    nets = {name: copy.deepcopy(found[name])
            for name in ("critic", "target_actor", "target_critic")}
    with torch.no_grad():  # the networks as they were when the last round's loss was computed
        for name, net in nets.items():
            for param, value in zip(net.parameters(), last[name]):
                param.copy_(value)
    target_actor, target_critic, critic = (nets[n] for n in ("target_actor", "target_critic",
                                                             "critic"))
    with torch.no_grad():
        next_actions = torch.tanh(target_actor(batch["next_obs"])[1])
        next_q = target_critic(batch["next_critic_obs"], next_actions)
        y = batch["rewards"] + gamma * (1 - batch["terminated"][:, None]) * next_q
        q = critic(batch["critic_obs"], batch["actions"])
    assert batch["rewards"].shape == y.shape == (found["args"].batch_size, N)
    assert torch.allclose(found["td_target"], y, atol=1e-5)
    loss = sum(((q[:, i] - y[:, i]) ** 2).mean() for i in range(N))
    assert torch.allclose(found["critic_loss"].detach(), loss, rtol=1e-5)

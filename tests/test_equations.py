"""The paper's equations by hand: plain loops over UAVs, heads and taps against the scripts'
batched lines, each on a case where a one-character bug in the script changes the value (an
asymmetric graph, a world where the critics' x is not the actors' o)."""

import contextlib
import copy
import io
import math
import runpy

import numpy as np
import pytest
import torch
import torch.nn as nn

from conftest import ALGORITHMS, ROOT, TINY, run_for_globals
import training_run

gt = runpy.run_path(str(ROOT / "graph_transformer_maddpg.py"), run_name="gt_module")
ASYMMETRIC = np.array([[[False, True, False],  # UAV 0 hears 1, 1 hears 2, 2 hears 0 and 1
                        [False, False, True],
                        [True, True, False]]])
"""a comm graph of 3 UAVs whose transpose is another graph: S and S^T, i -> j and j -> i differ"""


def three_uavs(seed=0, features=5):
    generator = torch.Generator().manual_seed(seed)
    nodes = torch.randn(1, 3, features, generator=generator)
    pos = torch.rand(1, 3, 3, generator=generator).numpy()
    return nodes, pos


def test_graph_attention_is_eq_1_to_3_computed_by_a_loop_over_uavs_and_heads():
    """For each receiver i, head and sender j in N(i) = {i} and i's neighbours:
    q_i = W_q h_i + b_q, k_j = W_k h_j + b_k, v_j = W_v h_j + b_v, e_ij = W_e e_ij + b_e (Eq. 1);
    a_ij = exp(q_i . (k_j + e_ij) / sqrt(d)) / sum_u exp(q_i . (k_u + e_iu) / sqrt(d)) (Eq. 2);
    out_i = W^O Concat_h(sum_j a_ij (v_j + e_ij)) + b^O + W_r h_i + b_r (Eq. 3 and the skip)."""
    torch.manual_seed(0)
    heads, out_dim = 2, 4
    layer = gt["GraphAttention"](5, out_dim, heads)
    nodes, pos = three_uavs()
    graph = gt["make_graph"](ASYMMETRIC, pos, "cpu")
    d, width = layer.dim, heads * layer.dim
    W, b = layer.W_qkv.weight.detach(), layer.W_qkv.bias.detach()
    h = nodes[0]
    expected = torch.zeros(3, out_dim)
    for i in range(3):
        senders = [j for j in range(3) if j == i or ASYMMETRIC[0, i, j]]
        concat = []
        for head in range(heads):
            cut = slice(head * d, (head + 1) * d)
            q = W[:width][cut] @ h[i] + b[:width][cut]
            scores, values = [], []
            for j in senders:
                offset = torch.as_tensor(pos[0, j] - pos[0, i])
                edge_in = torch.cat([offset, offset.norm().reshape(1)])
                e = layer.W_e.weight.detach()[cut] @ edge_in + layer.W_e.bias.detach()[cut]
                k = W[width:2 * width][cut] @ h[j] + b[width:2 * width][cut]
                v = W[2 * width:][cut] @ h[j] + b[2 * width:][cut]
                scores.append(math.exp(float(q @ (k + e)) / math.sqrt(d)))
                values.append(v + e)
            concat.append(sum(s / sum(scores) * v for s, v in zip(scores, values)))
        expected[i] = (layer.W_o(torch.cat(concat)) + layer.W_r(h[i])).detach()
    assert torch.allclose(layer(nodes, graph)[0].detach(), expected, atol=1e-5)


@pytest.mark.parametrize("script", ["graph_maddpg", "graph_transformer_maddpg"])
def test_a_graph_filter_is_the_sum_over_taps_of_s_to_the_k_x_h_k(script):
    """Y = sum_{k<K} S^k X H_k + b_0 on an asymmetric graph, S the adjacency divided by each row's
    degree (an isolated UAV's row is zero): powers of S by repeated products, by hand."""
    found = runpy.run_path(str(ROOT / f"{script}.py"), run_name="definitions")
    torch.manual_seed(0)
    layer = found["GraphFilter"](5, 4, 3)
    nodes, pos = three_uavs()
    adj = ASYMMETRIC[0].astype(float)
    S = adj / np.maximum(adj.sum(axis=1, keepdims=True), 1.0)
    x = nodes[0].numpy().astype(float)
    expected, power = layer.taps[0].bias.detach().numpy().astype(float), np.eye(3)
    for tap in layer.taps:
        expected = expected + power @ x @ tap.weight.detach().numpy().T
        power = power @ S
    graph = (found["normalized_adjacency"](ASYMMETRIC, "cpu") if script == "graph_maddpg"
             else gt["make_graph"](ASYMMETRIC, pos, "cpu"))
    assert np.allclose(layer(nodes, graph)[0].detach().numpy(), expected, atol=1e-5)


def run_watching_the_rounds(script, monkeypatch, *flags):
    """A TINY run of the script; returns its globals and, taken just before the last critic step
    and the last actor step, copies of every network (as the losses of that round read them) and
    of the gradients the step is about to apply."""
    taken, init = {}, training_run.TrainingRun.__init__

    def init_and_watch(self, args, variant, modules, policy_factory):
        init(self, args, variant, modules, policy_factory)
        nets = ("actor", "critic", "target_actor", "target_critic")

        def take(step_of):
            def hook(optimizer, *_):
                taken[step_of] = {name: copy.deepcopy(modules[name]) for name in nets}
                taken[step_of]["grads"] = [p.grad.clone() for group in optimizer.param_groups
                                           for p in group["params"]]
            return hook

        modules["critic_optimizer"].register_step_pre_hook(take("critic"))
        modules["actor_optimizer"].register_step_pre_hook(take("actor"))

    monkeypatch.setattr(training_run.TrainingRun, "__init__", init_and_watch)
    with contextlib.redirect_stdout(io.StringIO()):
        found = run_for_globals(script, *TINY, *flags)
    return found, taken


def bootstrap(script, nets, batch):
    """Q'_i(x', a'_1..a'_N) with a'_j = mu'(o'_j, p'_j), each script's networks called by hand:
    the critics read critic_obs (x), the actors obs (o); the transformer's critic also its own
    stored next state."""
    actor, critic = nets["target_actor"], nets["target_critic"]
    if script == "maddpg":
        return critic(batch["next_critic_obs"], actor(batch["next_obs"])[0])
    if script == "rmaddpg":
        return critic(batch["next_critic_obs"], actor(batch["next_obs"], batch["next_actor_h"])[0])
    if script == "graph_maddpg":
        graph = (batch["next_adj"] / batch["next_adj"].sum(-1, keepdim=True).clamp(min=1)).float()
        return critic(batch["next_critic_obs"], actor(batch["next_obs"], graph)[0])
    graph = gt["make_graph"](batch["next_adj"], batch["next_pos"], "cpu")
    next_actions = actor(batch["next_obs"], graph, batch["next_actor_h"])[0]
    return critic(batch["next_critic_obs"], next_actions, batch["next_pos"],
                  batch["next_critic_h"])[0]


def q_values(script, critic, batch, actions):
    """Q_i(x, a_1..a_N) of every i [batch, N] (the transformer's critic from its stored state)."""
    if script == "graph_transformer_maddpg":
        return critic(batch["critic_obs"], actions, batch["pos"], batch["critic_h"])[0]
    return critic(batch["critic_obs"], actions)


def clipped_by_hand(script, net, max_norm):
    """The gradients of net after the scripts' clip, by nn.utils.clip_grad_norm_ on each UAV's own
    network (maddpg.py, rmaddpg.py: critic.q[i], actor.mu[i]) or on the one shared network."""
    if script in ("maddpg", "rmaddpg"):
        groups = net.q if hasattr(net, "q") else net.mu
    else:
        groups = [net]
    for group in groups:
        nn.utils.clip_grad_norm_(group.parameters(), max_norm)
    return [param.grad for param in net.parameters()]


@pytest.mark.parametrize("script", ALGORITHMS)
def test_the_td_target_and_the_critic_loss_of_a_round_by_hand(script, monkeypatch):
    """Eq. (7) and (6) recomputed from the last round's batch with the networks as they were at its
    critic step, on a world where targets are reported every 4 steps (critic_obs, which sees them
    always, is then not obs): y_i = r_i + gamma (1 - d) Q'_i(x', a'), L = sum_i or mean_i of
    mean_batch (Q_i(x, a) - y_i)^2 (per-agent critics sum, a shared one averages), and the
    gradient the critic step applies, clipped (a clip of 0.01 binds every UAV's critic)."""
    found, taken = run_watching_the_rounds(script, monkeypatch, "--target-report-every", "4",
                                           "--max-grad-norm", "0.01")
    batch, args, nets = found["batch"], found["args"], taken["critic"]
    assert not torch.equal(batch["obs"], batch["critic_obs"])  # a swap of the two would show
    with torch.no_grad():
        y = batch["rewards"] + args.gamma * (1 - batch["terminated"][:, None]) * bootstrap(
            script, nets, batch)
    q = q_values(script, nets["critic"], batch, batch["actions"])
    per_agent = [((q[:, i] - y[:, i]) ** 2).mean() for i in range(args.num_agents)]
    loss = sum(per_agent) / (1 if script in ("maddpg", "rmaddpg") else args.num_agents)
    assert torch.allclose(found["td_target"], y, atol=1e-5)
    assert torch.allclose(found["critic_loss"].detach(), loss.detach(), rtol=1e-5)
    loss.backward()
    by_hand = clipped_by_hand(script, nets["critic"], args.max_grad_norm)
    for applied, expected in zip(taken["critic"]["grads"], by_hand):
        assert torch.allclose(applied, expected, rtol=1e-4, atol=1e-7)


def test_the_actor_loss_of_eq_9_and_its_gradient_by_hand(monkeypatch):
    """maddpg.py's last actor step: for each UAV i apart, a_i = mu_i(o_i) and the other actions as
    stored, J_i = mean_batch Q_i(x, a_1..a_N) - actor_reg * mean(u_i^2), u_i the pre-tanh output;
    the loss is -sum_i J_i, and its gradient, clipped for each mu_i on its own, is the one the
    actor step applies."""
    found, taken = run_watching_the_rounds("maddpg", monkeypatch, "--policy-delay", "1",
                                           "--max-grad-norm", "0.01", "--target-report-every", "4")
    batch, args, nets = found["batch"], found["args"], taken["actor"]
    actor, critic = nets["actor"], nets["critic"]
    actions, pre_tanh = actor(batch["obs"])  # [batch, N, act_dim]: row i is mu_i(o_i)
    loss = 0.0
    for i in range(args.num_agents):
        joint = torch.cat([batch["actions"][:, :i], actions[:, i:i + 1],
                           batch["actions"][:, i + 1:]], dim=1)
        q_i = critic(batch["critic_obs"], joint)[:, i]
        loss = loss - q_i.mean() + args.actor_reg * pre_tanh[:, i].pow(2).mean()
    assert torch.allclose(found["actor_loss"].detach(), loss.detach(), rtol=1e-5)
    actor.zero_grad()
    loss.backward()
    for applied, expected in zip(nets["grads"], clipped_by_hand("maddpg", actor, 0.01)):
        assert torch.allclose(applied, expected, rtol=1e-4, atol=1e-7)


def test_rmaddpgs_actor_step_from_the_stored_state_by_hand(monkeypatch):
    """rmaddpg.py's last actor step: for each UAV i apart, a_i = tanh(u_i), (u_i, p'_i) =
    mu_i(o_i, p_i) stepped once from the state p_i stored with the transition (actor_h, not the
    state after it), the other actions as stored; the loss -sum_i [mean_batch Q_i(x, a_1..a_N) -
    actor_reg * mean(u_i^2)], and its gradient, clipped for each mu_i on its own, is the one the
    actor step applies."""
    found, taken = run_watching_the_rounds("rmaddpg", monkeypatch, "--policy-delay", "1",
                                           "--max-grad-norm", "0.01", "--target-report-every", "4")
    batch, args, nets = found["batch"], found["args"], taken["actor"]
    actor, critic = nets["actor"], nets["critic"]
    assert not torch.equal(batch["actor_h"], batch["next_actor_h"])  # a swap would show
    loss = 0.0
    for i, mu_i in enumerate(actor.mu):
        pre_tanh, _ = mu_i(batch["obs"][:, i], batch["actor_h"][:, i])  # [batch, act_dim]
        joint = torch.cat([batch["actions"][:, :i], torch.tanh(pre_tanh)[:, None],
                           batch["actions"][:, i + 1:]], dim=1)
        q_i = critic(batch["critic_obs"], joint)[:, i]
        loss = loss - q_i.mean() + args.actor_reg * pre_tanh.pow(2).mean()
    assert torch.allclose(found["actor_loss"].detach(), loss.detach(), rtol=1e-5)
    actor.zero_grad()
    loss.backward()
    for applied, expected in zip(nets["grads"], clipped_by_hand("rmaddpg", actor, 0.01)):
        assert torch.allclose(applied, expected, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("form", ["FACMAC", "Eq. (8)"])
def test_the_transformers_actor_step_through_one_step_of_bptt_by_hand(form, monkeypatch):
    """graph_transformer_maddpg.py's last actor step, sample by sample: the state it starts from
    is the stored zero at an episode's first step, else mu's state after stepping again from the
    step before (prev_obs, its graph, prev_actor_h): one step of BPTT. Then a = mu(o, S, p_in) and
    the loss -mean_{batch, i} Q_i(x, c_i, a_1..a_N) with every a_j the actor's (FACMAC), or with
    only a_i the actor's, the others as stored (Eq. 8, by a loop over i), + actor_reg * mean(u^2);
    its gradient, clipped, is the one the step applies. Episodes of 5 steps give both branches, 4
    UAVs comm graphs that change from step to step."""
    flags = ["--policy-delay", "1", "--max-grad-norm", "0.01", "--target-report-every", "4",
             "--max-steps", "5", "--total-episodes", "160",  # TINY's 800 env steps
             "--num-agents", "4",  # on 3 UAVs each hears both others: no graph changes
             *(["--no-centralised-gradient"] if form == "Eq. (8)" else [])]
    found, taken = run_watching_the_rounds("graph_transformer_maddpg", monkeypatch, *flags)
    batch, args, nets = found["batch"], found["args"], taken["actor"]
    actor, critic = nets["actor"], nets["critic"]
    first = batch["first_step"] > 0
    assert first.any() and (~first).any() and not torch.equal(batch["prev_adj"], batch["adj"])
    starts = []
    for b in range(len(first)):
        if first[b]:
            starts.append(batch["actor_h"][b])
            continue
        before = gt["make_graph"](batch["prev_adj"][b:b + 1], batch["prev_pos"][b:b + 1], "cpu")
        _, _, again = actor(batch["prev_obs"][b:b + 1], before, batch["prev_actor_h"][b:b + 1])
        starts.append(again[0])
    graph = gt["make_graph"](batch["adj"], batch["pos"], "cpu")
    actions, pre_tanh, _ = actor(batch["obs"], graph, torch.stack(starts))  # [batch, N, act_dim]
    stored, n = batch["actions"], args.num_agents
    if form == "FACMAC":
        q = critic(batch["critic_obs"], actions, batch["pos"], batch["critic_h"])[0]  # [batch, N]
    else:
        q = torch.stack([critic(batch["critic_obs"], torch.cat(
            [stored[:, :i], actions[:, i:i + 1], stored[:, i + 1:]], dim=1), batch["pos"],
            batch["critic_h"])[0][:, i] for i in range(n)], dim=1)
    loss = -q.mean() + args.actor_reg * pre_tanh.pow(2).mean()
    assert torch.allclose(found["actor_loss"].detach(), loss.detach(), rtol=1e-5)
    actor.zero_grad()
    loss.backward()
    by_hand = clipped_by_hand("graph_transformer_maddpg", actor, 0.01)
    for applied, expected in zip(nets["grads"], by_hand):
        assert torch.allclose(applied, expected, rtol=1e-4, atol=1e-7)

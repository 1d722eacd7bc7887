"""Past the paper, for more UAVs: graph_transformer_maddpg.py with the targets read as tokens.

Each UAV reads its K nearest targets (--target-slots), each slot flagged with what its teammates
share (--share-target-distances), as a set: TargetAttention, attention over the slots with the UAV
the receiver, in actor and critic before their graph layers, so one network reads any number of
targets. Not in the paper: `diff graph_transformer_maddpg.py scale/target_attention_maddpg.py` is
the idea alone. Its commands and measurements: docs/scale.md. Run from anywhere:
    python scale/target_attention_maddpg.py --eval-num-agents 6 9 12 15 20
"""

import copy
import dataclasses
import os
import sys

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the ladder's
import env_wargame  # noqa: E402 (the world and the plumbing, from the repository's root)
import training_run  # noqa: E402

VARIANT = "target_attention_maddpg"
SIZE_AGNOSTIC = True  # whether one trained network acts for any number of UAVs (graph variants)
NETWORK_ARGS = ("hidden_dim", "graph_taps", "heads", "actor_transformer",
                "critic_transformer", "target_tokens")  # Args that shape the networks


@dataclasses.dataclass
class Args:
    # TRY NOT TO MODIFY: arguments every variant shares
    exp_name: str = VARIANT
    """name of the experiment: its run folder is <output_dir>/<exp_name>__<seed>__<time>"""
    seed: int = 1
    """seed of the training envs, of torch and of the replay sampling"""
    torch_deterministic: bool = True
    """deterministic torch algorithms: the same seed gives the same progress.csv"""
    cuda: bool = False
    """train on a GPU when there is one (the CPU is the tested path)"""
    threads: int = 1
    """torch CPU threads (1 is fastest for these small networks: run two seeds to use two cores)"""
    output_dir: str = "runs"
    """folder that receives one sub-folder per run"""
    num_agents: int = 3
    """number of UAVs, and of targets (the paper: 3, 6 and 9)"""
    num_envs: int = 32
    """env copies stepped together; a copy's step counts as one env step (this repo's choice)"""
    max_steps: int = 25
    """training episode length (the paper: 25); episodes are truncated, never terminated"""
    eval_episodes: int = 100
    """noise-free evaluation episodes, on the fixed evaluation seed"""
    eval_max_steps: int = 100
    """evaluation episode length: longer than training's, to measure the steps to the goal"""
    eval_num_agents: tuple[int, ...] = (6, 9) if SIZE_AGNOSTIC else ()
    """other UAV counts to evaluate on, zero-shot (graph variants: MADDPG's input size is fixed)"""
    eval_only: bool = False
    """train nothing: evaluate the model in --checkpoint"""
    checkpoint: str = ""
    """a model.pt written by this script, for --eval-only"""
    init_from: str = ""
    """a model.pt to train on from (any N for graph variants); of this N, it resumes that run"""
    capture_gif: bool = True
    """also animate the first evaluation episode (trajectory.gif, a few seconds)"""
    reward: str = "coverage"
    """the reward trained on and scored: coverage (see env), matching (EMP) or eq10 (the paper's)"""
    share_covered: bool = True
    """UAVs share the targets they cover: each target slot flags one a nearer teammate is on"""
    target_report_every: int = 1
    """targets are in the observations every k steps only (1: always; more: memory matters)"""
    # ALGO LOGIC: the world's options for scale (env_wargame.OPTIONS)
    share_target_distances: bool = True
    """UAVs share their distances to the targets: each target slot also says how near the nearest
    teammate is and how many are nearer (Fair-MARL's occupancy flag)"""
    target_slots: int = 6
    """the nearest targets a UAV reads, a slot each, empty where there are fewer targets (3: what
    the ladder reads; 6: what the stage on 6 UAVs reads, docs/scale.md)"""
    # ALGO LOGIC: the algorithm's own arguments
    total_episodes: int = 40_000
    """training episodes of all env copies (the paper: 25,000): past the flattening, for scale"""
    buffer_size: int = 100_000
    """replay buffer capacity (the paper: 5e5 or 1e6): the five GRU states stored go stale"""
    batch_size: int = 256
    """transitions per gradient step (the paper: 1024, a round several times as long)"""
    gamma: float = 0.95
    """discount factor (MADDPG: 0.95)"""
    tau: float = 0.01
    """soft target update rate (the paper: 0.01)"""
    actor_lr: float = 1e-3
    """actor learning rate (the paper: 0.001)"""
    critic_lr: float = 1e-3
    """critic learning rate (the paper: 0.01, which fell below random or oscillated here)"""
    hidden_dim: int = 64
    """channels of graph layers and GRU states (the paper: 16, at which UAVs circled targets)"""
    graph_taps: int = 3
    """K, the taps of each graph filter: tap k hears the UAVs k hops away (not in the paper)"""
    heads: int = 4
    """attention heads of a graph transformer layer, hidden_dim // heads wide (not in the paper)"""
    actor_transformer: bool = True
    """attention in the actor (--no-actor-transformer: graph filters, Table 1's "GT on critic")"""
    critic_transformer: bool = True
    """attention in the critic (--no-critic-transformer: graph filters, Table 1's "GT on actor")"""
    rnn: bool = True
    """carry the GRU states p_i, c_i through the episode (--no-rnn: zero them every step)"""
    target_tokens: bool = True
    """read the target slots as tokens, attended over (TargetAttention): one set of weights for any
    number of them (--no-target-tokens: flat slots, as the ladder reads them)"""
    centralised_gradient: bool = True
    """actor loss -mean_i Q_i(x, mu(o_1)..mu(o_N)), one critic call (FACMAC); --no-: Eq. (8)'s N"""
    max_grad_norm: float = 0.5
    """clip of each network's global gradient norm (MADDPG's 0.5, which it applies per tensor)"""
    actor_reg: float = 1e-3
    """weight of the penalty on the actor's pre-tanh output, against saturation (MADDPG: 1e-3)"""
    policy_delay: int = 2
    """rounds per actor update and soft target update (TD3: 2; MADDPG: 1): fewer, better-aimed
    actor steps, each following a critic that moved more, and cheaper rounds"""
    update_every: int = 100
    """env steps between update rounds (MADDPG: 100): each steps the critics, every policy_delay-th
    the actors and the targets too"""
    learning_starts: int = 25_600
    """transitions collected before the first update (MADDPG: 1024 * 25)"""
    noise_start: float = 0.3
    """std of the Gaussian exploration noise at the start of training (this repo's choice)"""
    noise_end: float = 0.05
    """std of the exploration noise at the end of its linear decay (this repo's choice)"""
    noise_decay_fraction: float = 0.5
    """fraction of the training episodes over which the noise decays (this repo's choice)"""


# ALGO LOGIC: networks
class GraphFilter(nn.Module):
    """The paper's graph convolution y = sum_k h_k S^k x (after Gama et al.), a weight matrix H_k
    per tap: Y = sum_{k<K} S^k X H_k + b_0, X [..., N, in] a row per UAV, S [..., N, N] the comm
    graph -> [..., N, out], one set of weights for every UAV. Apart from the paper: S is not its
    Laplacian but the adjacency divided by each row's degree (a neighbour average, as Gama et al.'s
    local normalisation), the comm graph links each UAV to the 2 nearest it hears, not every UAV
    within epsilon (so S need not be symmetric), and tap 0 has a bias (docs/variants.md)."""

    def __init__(self, in_dim, out_dim, taps):
        super().__init__()
        self.taps = nn.ModuleList(nn.Linear(in_dim, out_dim, bias=k == 0) for k in range(taps))

    def forward(self, x, graph):
        out = self.taps[0](x)  # k = 0: the node's own features: an isolated UAV still acts
        for tap in self.taps[1:]:
            x = graph["S"] @ x  # one hop further: S [..., N, N] @ X [..., N, F], dense
            out = out + tap(x)
        return out


class GraphAttention(nn.Module):
    """Multi-head attention of each UAV i over N(i), itself and its neighbours on the comm graph,
    with edge features e_ij = (dx, dy, dz, distance) from i to j (Shi et al. 2020). In each head:
      (1) q_i = W_q h_i + b_q, k_j = W_k h_j + b_k, e_ij = W_e e_ij + b_e
      (2) a_ij = <q_i, k_j + e_ij> / sum_{u in N(i)} <q_i, k_u + e_iu>
      (3) MultiHead(h_i) = Concat(head_1..head_H) W^O, head = sum_{j in N(i)} a_ij (v_j + e_ij)
    with the values v_j = W_v h_j + b_v and <q, k> = exp(q.k / sqrt(d)) for heads of width d: Shi
    et al.'s softmax, where the paper prints neither the exp nor the 1/sqrt(d). Then + W_r h_i +
    b_r (a root skip) and a ReLU. Dimensions [..., i, j, h, d], `...` the batch (and rows)."""

    def __init__(self, in_dim, out_dim, heads):
        super().__init__()
        self.heads, self.dim = heads, max(1, out_dim // heads)
        width = heads * self.dim
        # W_q, W_k and W_v stacked: three layers compute the same in other floats (docs/variants.md)
        self.W_qkv = nn.Linear(in_dim, 3 * width)
        self.W_e = nn.Linear(4, width)  # edge features (dx, dy, dz, distance) -> [h * d]
        self.W_o = nn.Linear(width, out_dim)  # W^O, Eq. (3)
        self.W_r = nn.Linear(in_dim, out_dim)  # the root skip

    def attention(self, nodes, graph):
        """a_ij [..., i, j, h] of Eq. (2) and the values v_j + e_ij [..., i, j, h, d]."""
        heads = (self.heads, self.dim)
        q, k, v = self.W_qkv(nodes).unflatten(-1, (3, *heads)).unbind(-3)  # q_i, k_j, v_j, Eq. (1)
        e = self.W_e(graph["edges"]).unflatten(-1, heads)  # e_ij: [..., i, j, h, d]
        keys = k[..., None, :, :, :] + e  # k_j + e_ij: [..., i, j, h, d]
        scores = (q[..., :, None, :, :] * keys).sum(-1) / self.dim**0.5  # [..., i, j, h]
        in_reach = graph["mask"][..., None]  # j in N(i): [..., i, j, 1]
        weights = scores.masked_fill(~in_reach, float("-inf")).softmax(dim=-2)  # Eq. (2), over j
        return weights, v[..., None, :, :, :] + e  # v_j + e_ij: [..., i, j, h, d]

    def forward(self, nodes, graph):
        """nodes [..., N, in] (h_i of every UAV), graph of make_graph -> [..., N, out]."""
        weights, values = self.attention(nodes, graph)
        mixed = (weights[..., None] * values).sum(dim=-3)  # sum_j a_ij (v_j + e_ij): [..., i, h, d]
        return self.W_o(mixed.flatten(-2)) + self.W_r(nodes)  # Eq. (3), heads concatenated, + skip


class TargetAttention(nn.Module):
    """--target-tokens: each UAV attends over its target slots, Eq. (1)-(3) with UAV i the receiver
    and the targets t the senders (EPC's entity attention, Long et al. 2020), in each head:
      q_i = W_q h_i + b_q, k_t = W_k g_t + b_k, v_t = W_v g_t + b_v, e_it = W_e e_it + b_e
      a_it = softmax_t(q_i.(k_t + e_it) / sqrt(d)), out_i = W^O Concat_h(sum_t a_it (v_t + e_it))
    + W_r h_i + b_r, then a ReLU; h_i the rest of o_i, g_t the target slot's flags (a nearer
    teammate covers it, the shared distances), e_it = (dx, dy, distance) from i to t. The softmax
    runs over the slots that hold a target, however many: one set of weights for any N."""

    def __init__(self, obs_dim, slot_dim, num_slots, out_dim, heads):
        super().__init__()
        self.heads, self.dim, self.slot_dim = heads, max(1, out_dim // heads), slot_dim
        self.rest_dim, width = obs_dim - slot_dim * num_slots, heads * self.dim
        self.W_q, self.W_r = nn.Linear(self.rest_dim, width), nn.Linear(self.rest_dim, out_dim)
        self.W_kv = nn.Linear(slot_dim - 3, 2 * width)  # the flags: a slot less dx, dy, present
        self.W_e, self.W_o = nn.Linear(3, width), nn.Linear(width, out_dim)

    def forward(self, obs):
        """obs [..., N, obs_dim], its target slots after the own floats -> [..., N, out]."""
        heads, own = (self.heads, self.dim), env_wargame.WargameEnv.own_dim
        end = own + obs.shape[-1] - self.rest_dim  # where the target slots end: any N
        rest = torch.cat([obs[..., :own], obs[..., end:]], dim=-1)  # h_i
        slots = obs[..., own:end].unflatten(-1, (-1, self.slot_dim))  # [..., N, T, slot]
        offsets, present = slots[..., :2], slots[..., -1:] > 0
        edges = torch.cat([offsets, offsets.norm(dim=-1, keepdim=True)], dim=-1)  # e_it
        q = self.W_q(rest).unflatten(-1, heads)[..., None, :, :]  # [..., N, 1, h, d]
        k, v = self.W_kv(slots[..., 2:-1]).unflatten(-1, (2, *heads)).unbind(-3)  # [.., T, h, d]
        e = self.W_e(edges).unflatten(-1, heads)
        scores = (q * (k + e)).sum(-1) / self.dim**0.5  # [..., N, T, h]
        # no target reported (the memory world): every weight 0, not the NaN of an empty softmax
        weights = scores.masked_fill(~present, torch.finfo(scores.dtype).min).softmax(dim=-2)
        mixed = (weights[..., None] * present[..., None] * (v + e)).sum(dim=-3)  # [.., N, h, d]
        return torch.relu(self.W_o(mixed.flatten(-2)) + self.W_r(rest))


class NodeGRU(nn.GRUCell):
    """Eq. (5), p_{t+1} = RNN(h_t, p_t), one GRU cell for all UAVs (rmaddpg.py writes out its
    gates): features h_t (torch's x) and state p_t (torch's h), [..., N, hidden] -> p_{t+1}."""

    def forward(self, x, h):
        return super().forward(x.reshape(-1, x.shape[-1]), h.reshape(-1, h.shape[-1])).view_as(h)


def graph_layer(attention, n_in, n_out, taps, heads):
    return GraphAttention(n_in, n_out, heads) if attention else GraphFilter(n_in, n_out, taps)


def make_graph(adj, pos, device):
    """What the graph layers read, each [..., N, N, ...]: S, the attention mask (neighbours and
    self) and the edge features (dx, dy, dz, distance) from UAV i to UAV j."""
    adj, pos = torch.as_tensor(adj, device=device), torch.as_tensor(pos, device=device)
    offsets = pos.unsqueeze(-3) - pos.unsqueeze(-2)  # [..., i, j, 3]
    mask = adj | torch.eye(adj.shape[-1], device=device).bool()
    edges = torch.cat([offsets, offsets.norm(dim=-1, keepdim=True)], dim=-1)
    return {"S": normalized_adjacency(adj, device), "mask": mask, "edges": edges}


def normalized_adjacency(adj, device):
    """S of comm graphs [batch, N, N]: a UAV averages its neighbours; an isolated UAV's row is 0."""
    adj = torch.as_tensor(adj, device=device).float()
    return adj / adj.sum(dim=-1, keepdim=True).clamp(min=1.0)  # by the local degree: never / 0


class Actor(nn.Module):
    """a_i, p_i' = mu(o_i, p_i, S): two graph layers, so UAV i hears the UAVs up to 2 hops away on
    the comm graph with attention (one hop a layer), 2(K-1) with graph filters of K taps."""

    def __init__(self, obs_dim, act_dim, hidden_dim, taps, heads, transformer=True,
                 carry_state=True, tokens=None):
        super().__init__()
        self.read_targets = tokens and TargetAttention(obs_dim, *tokens, hidden_dim, heads)
        in_dim = hidden_dim if tokens else obs_dim
        self.embed = graph_layer(transformer, in_dim, hidden_dim, taps, heads)
        self.core = graph_layer(transformer, hidden_dim, hidden_dim, taps, heads)
        self.gru, self.carry_state = NodeGRU(hidden_dim, hidden_dim), carry_state  # False: zeros
        self.head = nn.Linear(hidden_dim, act_dim)

    def forward(self, obs, comm_graph, h):
        """obs [batch, N, obs_dim], h [batch, N, hidden] -> actions, pre-tanh values, next state."""
        obs = self.read_targets(obs) if self.read_targets else obs  # [batch, N, hidden]
        hidden = torch.relu(self.embed(obs, comm_graph))
        features = torch.relu(self.core(hidden, comm_graph))  # [batch, N, hidden]
        # Eq. (5) after the graph layers (the paper's comes before): p_i keeps what i heard
        features = self.gru(features, h if self.carry_state else torch.zeros_like(h))
        pre_tanh = self.head(features)  # [batch, N, act_dim]
        return torch.tanh(pre_tanh), pre_tanh, features


class Critic(nn.Module):
    """Q_i(o_1..o_N, c_i, a_1..a_N), c_i its own GRU state: a graph network over [o_i, a_i]."""

    def __init__(self, obs_dim, act_dim, hidden_dim, taps, heads, transformer=True,
                 carry_state=True, tokens=None):
        super().__init__()
        self.read_targets = tokens and TargetAttention(obs_dim, *tokens, hidden_dim, heads)
        in_dim = hidden_dim if tokens else obs_dim
        self.embed = graph_layer(transformer, in_dim + act_dim, hidden_dim, taps, heads)
        self.core = graph_layer(transformer, hidden_dim, hidden_dim, taps, heads)
        self.gru, self.carry_state = NodeGRU(hidden_dim, hidden_dim), carry_state  # False: zeros
        self.head = nn.Linear(hidden_dim, 1)

    def forward(self, obs, actions, positions, h):
        """Q_i(x, c_i, a_1..a_N) of every i [batch, N] and the next states c'_i [batch, N, hidden];
        positions [batch, N, 3] give the edge features of the complete graph the critic builds."""
        return self.q_and_state(self.graph_features(obs, actions, positions), h)

    def q_own_action(self, obs, stored_actions, new_actions, positions, h):
        """Eq. (8)'s Q_i of every i: a_i from the current actor, the other agents' actions as
        stored. Row i of `joint` is critic i's joint action: one call for the N of a loop over i
        (a test holds the two equal, values and gradients), each row a graph read at node i."""
        n = obs.shape[1]
        own = torch.eye(n, dtype=torch.bool, device=obs.device)[..., None]  # j == i
        joint = torch.where(own, new_actions.unsqueeze(1),  # [batch, row i, agent j, act_dim]
                            stored_actions.unsqueeze(1))
        obs_rows, positions_rows = (t.unsqueeze(1).expand(-1, n, -1, -1)  # [batch, row, N, .]
                                    for t in (obs, positions))
        features = self.graph_features(obs_rows, joint, positions_rows)  # [batch, row, N, hidden]
        own_features = features.diagonal(dim1=1, dim2=2).transpose(1, 2)  # node i of row i
        return self.q_and_state(own_features, h)  # the GRU and head run only where Q_i is read

    def graph_features(self, obs, actions, positions):
        """The graph layers over the complete graph of nodes [o_i, a_i]: [..., N, hidden]."""
        n = obs.shape[-2]
        complete = ~torch.eye(n, dtype=torch.bool, device=obs.device)
        graph = make_graph(complete.expand(*obs.shape[:-1], n), positions, obs.device)
        obs = self.read_targets(obs) if self.read_targets else obs  # [..., N, hidden]
        nodes = torch.cat([obs, actions], dim=-1)
        return torch.relu(self.core(torch.relu(self.embed(nodes, graph)), graph))

    def q_and_state(self, features, h):
        state = self.gru(features, h if self.carry_state else torch.zeros_like(h))  # Eq. (5)
        # the head reads f + c' (not the paper's): where the state saturates, it still reads f
        return self.head(features + state).squeeze(-1), state


def make_policy(actor, device):
    """The noise-free policy that evaluation runs: act_fn(obs, info) -> actions [E, N, 3]."""
    memory = {}  # the actor's state, zero at each rollout's first step (a fresh act_fn per rollout)
    def act_fn(obs, info):
        with torch.inference_mode():
            obs = torch.as_tensor(obs, device=device)
            h = memory.get("h", torch.zeros(*obs.shape[:2], actor.head.in_features, device=device))
            actions, _, memory["h"] = actor(obs, make_graph(info["adj"], info["pos"], device), h)
            return actions.cpu().numpy()
    return act_fn


if __name__ == "__main__":
    # TRY NOT TO MODIFY: the command line, seeding, device, the world
    args = training_run.parse_args(__file__, Args, SIZE_AGNOSTIC, NETWORK_ARGS)
    torch.manual_seed(args.seed)
    torch.use_deterministic_algorithms(args.torch_deterministic)
    torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.cuda and torch.cuda.is_available() else "cpu")
    env = env_wargame.WargameEnv(args.num_agents, num_envs=args.num_envs, max_steps=args.max_steps,
                                 seed=args.seed, **training_run.world_options(args))
    E, N, obs_dim, act_dim = env.num_envs, env.num_agents, env.obs_dim, env.act_dim

    # ALGO LOGIC: networks, their targets and optimizers
    sizes = (obs_dim, act_dim, args.hidden_dim, args.graph_taps, args.heads)
    tokens = (env.target_slot_dim, env.k_targets) if args.target_tokens else None  # width, count
    actor = Actor(*sizes, transformer=args.actor_transformer, carry_state=args.rnn,
                  tokens=tokens).to(device)
    critic = Critic(*sizes, transformer=args.critic_transformer, carry_state=args.rnn,
                    tokens=tokens).to(device)
    target_actor, target_critic = copy.deepcopy(actor), copy.deepcopy(critic)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.actor_lr)
    critic_optimizer = torch.optim.Adam(critic.parameters(), lr=args.critic_lr)
    models = {"actor": actor, "critic": critic, "target_actor": target_actor,
              "target_critic": target_critic}
    optimizers = {"actor_optimizer": actor_optimizer, "critic_optimizer": critic_optimizer}

    # TRY NOT TO MODIFY: --eval-only evaluates a checkpoint and stops; --init-from starts from one
    run = training_run.TrainingRun(args, VARIANT, models | optimizers,
                                   lambda: make_policy(actor, device))
    if args.eval_only:
        run.evaluate()
        sys.exit(0)

    # ALGO LOGIC: what the replay buffer keeps of a transition, each field's shape and type
    transition = {"obs": ((N, obs_dim), np.float32), "actions": ((N, act_dim), np.float32),
                  "rewards": ((N,), np.float32), "next_obs": ((N, obs_dim), np.float32),
                  "critic_obs": ((N, obs_dim), np.float32),  # o with every target in: critics' x
                  "next_critic_obs": ((N, obs_dim), np.float32),
                  "terminated": ((), np.float32),
                  "adj": ((N, N), bool), "next_adj": ((N, N), bool),  # the comm graph moves: both
                  "pos": ((N, 3), np.float32), "next_pos": ((N, 3), np.float32),  # edge features
                  # the step before, for the actor's BPTT step (E rows up may be overwritten)
                  "prev_obs": ((N, obs_dim), np.float32), "first_step": ((), np.float32),
                  "prev_adj": ((N, N), bool), "prev_pos": ((N, 3), np.float32),
                  **{key: ((N, args.hidden_dim), np.float32)  # GRU states: in and out
                     for key in ("actor_h", "critic_h", "next_actor_h", "next_critic_h",
                                 "prev_actor_h")}}

    # TRY NOT TO MODIFY: the buffer, an array per field written as a ring, if it fits in memory
    buffer = run.replay_buffer(transition)
    buffer_pos, buffer_filled = 0, 0
    run.begin()  # every check passed: the run folder, progress.csv and the stop signals from here

    # TRY NOT TO MODIFY: the training loop's bookkeeping
    sample_rng = np.random.default_rng(args.seed)
    (episodes_done, global_step, update_rounds), steps_since_update = run.done_before, 0
    critic_loss = actor_loss = training_run.NOT_COMPUTED  # nan in progress.csv till computed
    while episodes_done < args.total_episodes:
        # TRY NOT TO MODIFY: a new episode in every copy (all copies share the horizon)
        obs, info = env.reset()
        episode = training_run.EpisodeTally(E, N)  # returns, collisions, ... for progress.csv

        # ALGO LOGIC: this episode's exploration noise, decaying linearly
        noise_std = args.noise_end + (args.noise_start - args.noise_end) * max(
            0.0, 1.0 - episodes_done / (args.noise_decay_fraction * args.total_episodes))
        h = {net: torch.zeros(E, N, args.hidden_dim, device=device) for net in ("actor", "critic")}
        prev = {"obs": np.zeros_like(obs), "adj": np.zeros_like(info["adj"]),  # before the first
                "pos": np.zeros_like(info["pos"])}  # step: nothing
        prev_actor_h = h["actor"]
        for step in range(args.max_steps):
            # ALGO LOGIC: act, with Gaussian exploration noise
            with torch.no_grad():
                obs_t = torch.as_tensor(obs, device=device)
                comm_graph = make_graph(info["adj"], info["pos"], device)
                actions, _, actor_h = actor(obs_t, comm_graph, h["actor"])  # [E, N, act_dim]
            actions = actions.cpu().numpy() + noise_std * sample_rng.standard_normal(actions.shape)
            actions = np.clip(actions, -1.0, 1.0).astype(np.float32)
            # the critic's own state c_i steps beside the actor, to be stored with the transition
            with torch.no_grad():
                actions_t = torch.as_tensor(actions, device=device)
                pos_t = torch.as_tensor(info["pos"], device=device)
                critic_obs_t = torch.as_tensor(info["critic_obs"], device=device)
                _, critic_h = critic(critic_obs_t, actions_t, pos_t, h["critic"])
            h_next = {"actor": actor_h, "critic": critic_h}

            # TRY NOT TO MODIFY: step the world and count the episode
            if run.should_stop(actions):  # Ctrl-C, SIGTERM or a non-finite action: stop here
                break
            next_obs, rewards, terminated, truncated, next_info = env.step(actions)
            global_step += E
            episode.add(rewards, next_info)

            # ALGO LOGIC: store (o, a, r, o') of every copy; a time limit is no termination
            slots = (buffer_pos + np.arange(E)) % args.buffer_size
            for key, value in {"obs": obs, "actions": actions, "rewards": rewards,
                               "next_obs": next_obs, "terminated": terminated,
                               "critic_obs": info["critic_obs"],
                               "next_critic_obs": next_info["critic_obs"],
                               "adj": info["adj"], "next_adj": next_info["adj"],
                               "pos": info["pos"], "next_pos": next_info["pos"],
                               **{"prev_" + key: value for key, value in prev.items()},
                               "first_step": float(step == 0)}.items():
                buffer[key][slots] = value
            for key, state in {"actor_h": h["actor"], "critic_h": h["critic"],  # the states in
                               "next_actor_h": actor_h, "next_critic_h": critic_h,  # and out
                               "prev_actor_h": prev_actor_h}.items():
                buffer[key][slots] = state.cpu().numpy()
            buffer_pos = (buffer_pos + E) % args.buffer_size
            buffer_filled = min(buffer_filled + E, args.buffer_size)
            prev, prev_actor_h = {"obs": obs, "adj": info["adj"], "pos": info["pos"]}, h["actor"]
            obs, info = next_obs, next_info
            h = h_next

            # ALGO LOGIC: an update round every update_every env steps, after learning_starts
            # The equations, for each UAV i, x = (o_1..o_N) the critics' view: critic_obs, each o_j
            # with every target in (Lowe et al.'s form), u_i the actor's pre-tanh a_i; the GRU
            # states stored with the transition (Algorithm 1's h, h'): p_i the actor's, c_i the
            # critic's own, and p'_i, c'_i after the step:
            #   y_i = r_i + gamma * Q'_i(x', c'_i, a'_1..a'_N) |_{a'_j = mu'(o'_j, p'_j)}    Eq. (7)
            #   L(theta_i) = E_{x, a, r, x'}[(Q_i(x, c_i, a_1..a_N) - y_i)^2]                Eq. (6)
            #   grad_theta J = E_x[grad_theta mean_i Q_i(x, c_i, a_1..a_N) |_{a_j = mu(o_j, p_j)}]
            #     - actor_reg * grad_theta E[u_i^2] (MADDPG's code); the gradient clipped    FACMAC
            #   --no-centralised-gradient: Eq. (8)-(9), only a_i = mu(o_i, p_i) new in Q_i
            #   every policy_delay-th round, after the actor step, for every target network:
            #   theta' <- tau * theta + (1 - tau) * theta'                               Algorithm 1
            # y_i bootstraps past a time limit (terminated is 0 there: episodes are only truncated)
            # One network serves every i (theta_i = theta), so the losses average over the UAVs
            if buffer_filled >= args.learning_starts:
                steps_since_update += E
            while steps_since_update >= args.update_every and not run.stop_requested():
                steps_since_update -= args.update_every
                # one minibatch for every i (Algorithm 1 and MADDPG's code draw one per agent)
                idx = sample_rng.integers(0, buffer_filled, args.batch_size)
                batch = {key: torch.as_tensor(v[idx], device=device) for key, v in buffer.items()}
                with torch.no_grad():  # obs [batch, N, obs_dim], states [batch, N, hidden]
                    next_graph = make_graph(batch["next_adj"], batch["next_pos"], device)
                    next_actions, _, _ = target_actor(batch["next_obs"], next_graph,
                                                      batch["next_actor_h"])  # a'_j, all j
                    next_q, _ = target_critic(batch["next_critic_obs"], next_actions,
                                              batch["next_pos"], batch["next_critic_h"])
                    not_done = 1.0 - batch["terminated"][:, None]
                    td_target = batch["rewards"] + args.gamma * not_done * next_q  # y_i, Eq. (7)
                q, _ = critic(batch["critic_obs"], batch["actions"], batch["pos"],
                              batch["critic_h"])  # [batch, N]: Q_i(x, c_i, a_1..a_N) of each i
                critic_loss = (q - td_target).pow(2).mean()  # Eq. (6), averaged: one critic for all
                critic_optimizer.zero_grad()
                critic_loss.backward()
                nn.utils.clip_grad_norm_(critic.parameters(), args.max_grad_norm)
                critic_optimizer.step()

                # the actor and the targets every policy_delay-th round only (TD3's delayed
                # policy update): each actor step then follows a critic that moved more
                if update_rounds % args.policy_delay == 0:
                    # Eq. (5) trained through one step of BPTT: p_i stepped again from the step
                    # before, so the gradient reaches what it wrote there; the critic's c_i steps
                    # once from its stored state (x hides nothing). rmaddpg.py steps p_i once, with
                    # no critic state: what each design buys, docs/variants.md's recurrence tables
                    prev_graph = make_graph(batch["prev_adj"], batch["prev_pos"], device)
                    _, _, h_again = actor(batch["prev_obs"], prev_graph, batch["prev_actor_h"])
                    first = batch["first_step"][:, None, None] > 0  # no step before: stored zeros
                    h_in = torch.where(first, batch["actor_h"], h_again)  # [batch, N, hidden]
                    comm_graph = make_graph(batch["adj"], batch["pos"], device)
                    new_actions, pre_tanh, _ = actor(batch["obs"], comm_graph, h_in)  # [b, N, 3]
                    if args.centralised_gradient:  # FACMAC: every a_j the current actor's
                        q_new, _ = critic(batch["critic_obs"], new_actions, batch["pos"],
                                          batch["critic_h"])
                    else:  # Eq. (8): Q_i with a_i from the current actor, the others as stored
                        q_new, _ = critic.q_own_action(batch["critic_obs"], batch["actions"],
                                                       new_actions, batch["pos"], batch["critic_h"])
                    actor_loss = -q_new.mean()  # ascend each Q_i: Eq. (9), or FACMAC's
                    actor_loss = actor_loss + args.actor_reg * pre_tanh.pow(2).mean()
                    actor_optimizer.zero_grad()
                    actor_loss.backward()
                    nn.utils.clip_grad_norm_(actor.parameters(), args.max_grad_norm)
                    actor_optimizer.step()

                    # soft target update, theta' <- tau * theta + (1 - tau) * theta' (Algorithm 1)
                    with torch.no_grad():
                        for net, target in [(actor, target_actor), (critic, target_critic)]:
                            for param, target_param in zip(net.parameters(), target.parameters()):
                                target_param.lerp_(param, args.tau)
                update_rounds += 1

        # TRY NOT TO MODIFY: a row of progress.csv per episode of all copies, while the run holds
        losses = (critic_loss, actor_loss)
        if run.should_stop(actions, losses):  # the episode in progress is not logged
            break
        episodes_done += E
        run.row(episodes_done, global_step, episode, losses, update_rounds)

    # TRY NOT TO MODIFY: save what was learned (also after Ctrl-C), then evaluate it
    run.save(episodes_done, update_rounds)  # ends here after Ctrl-C or a divergence
    run.evaluate()

"""Graph MADDPG on the UAV/radar world: Table 1's "Graph" row in Wei et al. (2023).

MADDPG whose actor and critic are graph convolutions Y = sum_k S^k X H_k (Khan et al. 2019, Gama
et al.'s filters) over the UAVs; one set of weights serves every UAV, so it acts for any N.
Where it departs from the paper, and why: the table in docs/variants.md.
"""

import copy
import dataclasses
import sys

import numpy as np
import torch
import torch.nn as nn

import env_wargame
import training_run

VARIANT = "graph_maddpg"
SIZE_AGNOSTIC = True  # whether one trained network acts for any number of UAVs (graph variants)
NETWORK_ARGS = ("hidden_dim", "graph_taps")  # Args that shape the networks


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
    # ALGO LOGIC: the algorithm's own arguments
    total_episodes: int = 60_000
    """training episodes of all env copies (the paper: 25,000): where the curve has flattened"""
    buffer_size: int = 1_000_000
    """replay buffer capacity in transitions (the paper: 5e5 or 1e6)"""
    batch_size: int = 1024
    """transitions per gradient step (the paper and MADDPG: 1024)"""
    gamma: float = 0.95
    """discount factor (MADDPG: 0.95)"""
    tau: float = 0.01
    """soft target update rate (the paper: 0.01)"""
    actor_lr: float = 1e-3
    """actor learning rate (the paper: 0.001)"""
    critic_lr: float = 1e-3
    """critic learning rate (the paper: 0.01, which fell below random or oscillated here)"""
    hidden_dim: int = 16
    """channels of the two graph-filter layers of actor and critic (16: the paper's Graph row)"""
    graph_taps: int = 3
    """K, the taps of each graph filter: tap k hears the UAVs k hops away (not in the paper)"""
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
            x = graph @ x  # one hop further: S [..., N, N] @ X [..., N, F], dense
            out = out + tap(x)
        return out


def normalized_adjacency(adj, device):
    """S of comm graphs [batch, N, N]: a UAV averages its neighbours; an isolated UAV's row is 0."""
    adj = torch.as_tensor(adj, device=device).float()
    return adj / adj.sum(dim=-1, keepdim=True).clamp(min=1.0)  # by the local degree: never / 0


class Actor(nn.Module):
    """a_i = mu(o_i, S): UAV i hears the UAVs 2(K-1) hops away on the comm graph (decentralised)."""

    def __init__(self, obs_dim, act_dim, hidden_dim, taps):
        super().__init__()
        self.embed = GraphFilter(obs_dim, hidden_dim, taps)
        self.core = GraphFilter(hidden_dim, hidden_dim, taps)
        self.head = nn.Linear(hidden_dim, act_dim)

    def forward(self, obs, comm_graph):
        """obs [batch, N, obs_dim], S [batch, N, N] -> actions in [-1, 1], pre-tanh values."""
        hidden = torch.relu(self.embed(obs, comm_graph))
        features = torch.relu(self.core(hidden, comm_graph))  # [batch, N, hidden]
        pre_tanh = self.head(features)  # [batch, N, act_dim]
        return torch.tanh(pre_tanh), pre_tanh


class Critic(nn.Module):
    """Q_i(o_1..o_N, a_1..a_N): a graph network over nodes [o_i, a_i] of the complete graph."""

    def __init__(self, obs_dim, act_dim, hidden_dim, taps):
        super().__init__()
        self.embed = GraphFilter(obs_dim + act_dim, hidden_dim, taps)
        self.core = GraphFilter(hidden_dim, hidden_dim, taps)
        self.head = nn.Linear(hidden_dim, 1)

    def forward(self, obs, actions):
        """Q_i(x, a_1..a_N) of every i: [batch, N, obs_dim], [batch, N, act_dim] -> [batch, N]."""
        return self.head(self.graph_features(obs, actions)).squeeze(-1)

    def q_own_action(self, obs, stored_actions, new_actions):
        """Eq. (8)'s Q_i of every i: a_i from the current actor, the other agents' actions as
        stored. Row i of `joint` is critic i's joint action: one call for the N of a loop over i
        (a test holds the two equal, values and gradients), each row a graph read at node i."""
        n = obs.shape[1]
        own = torch.eye(n, dtype=torch.bool, device=obs.device)[..., None]  # j == i
        joint = torch.where(own, new_actions.unsqueeze(1),  # [batch, row i, agent j, act_dim]
                            stored_actions.unsqueeze(1))
        features = self.graph_features(obs.unsqueeze(1).expand(-1, n, -1, -1), joint)
        return self.head(features).squeeze(-1).diagonal(dim1=1, dim2=2)  # Q_i at node i of row i

    def graph_features(self, obs, actions):
        """The graph layers over the complete graph of nodes [o_i, a_i]: [..., N, hidden]."""
        n = obs.shape[-2]
        graph = (1.0 - torch.eye(n, device=obs.device)) / max(n - 1, 1)  # degree-normalised
        nodes = torch.cat([obs, actions], dim=-1)
        return torch.relu(self.core(torch.relu(self.embed(nodes, graph)), graph))


def make_policy(actor, device):
    """The noise-free policy that evaluation runs: act_fn(obs, info) -> actions [E, N, 3]."""
    def act_fn(obs, info):
        with torch.inference_mode():
            obs = torch.as_tensor(obs, device=device)
            actions, _ = actor(obs, normalized_adjacency(info["adj"], device))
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
    actor = Actor(obs_dim, act_dim, args.hidden_dim, args.graph_taps).to(device)  # for all UAVs
    critic = Critic(obs_dim, act_dim, args.hidden_dim, args.graph_taps).to(device)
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
                  "adj": ((N, N), bool), "next_adj": ((N, N), bool)}  # the comm graph moves: both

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
        for step in range(args.max_steps):
            # ALGO LOGIC: act, with Gaussian exploration noise
            with torch.no_grad():
                obs_t = torch.as_tensor(obs, device=device)
                actions, _ = actor(obs_t, normalized_adjacency(info["adj"], device))  # [E, N, act]
            actions = actions.cpu().numpy() + noise_std * sample_rng.standard_normal(actions.shape)
            actions = np.clip(actions, -1.0, 1.0).astype(np.float32)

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
                               "adj": info["adj"], "next_adj": next_info["adj"]}.items():
                buffer[key][slots] = value
            buffer_pos = (buffer_pos + E) % args.buffer_size
            buffer_filled = min(buffer_filled + E, args.buffer_size)
            obs, info = next_obs, next_info

            # ALGO LOGIC: an update round every update_every env steps, after learning_starts
            # The equations, for each UAV i, x = (o_1..o_N) the critics' view: critic_obs, each o_j
            # with every target in (Lowe et al.'s form), u_i the actor's pre-tanh a_i; S the comm
            # graph stored with o, S' with o':
            #   y_i = r_i + gamma * Q'_i(x', a'_1..a'_N) |_{a'_j = mu'(o'_j, S')}            Eq. (7)
            #   L(theta_i) = E_{x, a, r, x'}[(Q_i(x, a_1..a_N) - y_i)^2]                     Eq. (6)
            #   D = grad_{theta_i} mu(a_i | o_i, S) * grad_{a_i} Q_i(x, a_1..a_N)            Eq. (8)
            #   grad_{theta_i} J(mu_i) = E_{x, a ~ D}[D |_{a_i = mu(o_i, S)}]                Eq. (9)
            #     - actor_reg * grad_{theta_i} E[u_i^2] (MADDPG's code); the gradient clipped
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
                with torch.no_grad():  # obs [batch, N, obs_dim], actions [batch, N, act_dim]
                    next_graph = normalized_adjacency(batch["next_adj"], device)  # [batch, N, N]
                    next_actions, _ = target_actor(batch["next_obs"], next_graph)  # a'_j, every j
                    next_q = target_critic(batch["next_critic_obs"], next_actions)  # [batch, N]
                    not_done = 1.0 - batch["terminated"][:, None]
                    td_target = batch["rewards"] + args.gamma * not_done * next_q  # y_i, Eq. (7)
                q = critic(batch["critic_obs"], batch["actions"])  # [batch, N]: Q_i(x, a_1..a_N)
                critic_loss = (q - td_target).pow(2).mean()  # Eq. (6), averaged: one critic for all
                critic_optimizer.zero_grad()
                critic_loss.backward()
                nn.utils.clip_grad_norm_(critic.parameters(), args.max_grad_norm)
                critic_optimizer.step()

                # the actor and the targets every policy_delay-th round only (TD3's delayed
                # policy update): each actor step then follows a critic that moved more
                if update_rounds % args.policy_delay == 0:
                    comm_graph = normalized_adjacency(batch["adj"], device)  # [batch, N, N]
                    new_actions, pre_tanh = actor(batch["obs"], comm_graph)  # [batch, N, act_dim]
                    q_new = critic.q_own_action(batch["critic_obs"], batch["actions"],
                                                new_actions)  # Eq. (8)
                    actor_loss = -q_new.mean()  # Eq. (9): ascend each Q_i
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

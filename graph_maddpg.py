"""Graph MADDPG on the UAV/radar world: the "Graph" row of Table 1 in Wei et al. (2023).

The UAVs form a graph (an edge when two are closer than comm_range); actor and critic are graph convolutions
(Graph Policy Gradients, Khan et al. 2019, with Gama et al.'s filters Y = sum_k S^k X H_k),
trained with the critic loss of Eq. (6)-(7) and the policy gradient of Eq. (8)-(9).
One set of weights serves every UAV, so a network trained on 3 UAVs acts for 6 or 9 (--eval-num-agents 3 6 9).
Per-agent tensors are [batch, num_agents, dim] throughout.
"""

import argparse
import ast
import copy
import csv
import dataclasses
import json
import os
import random
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from tqdm import tqdm

import env_wargame
from env_wargame import WargameEnv

VARIANT = "graph_maddpg"
SIZE_AGNOSTIC = True
"""whether one trained network can act for any number of UAVs (graph variants only)"""


@dataclass
class Args:
    # TRY NOT TO MODIFY: arguments every variant shares
    exp_name: str = VARIANT
    """name of this experiment: the run folder is runs/<exp_name>__<seed>__<time>"""
    seed: int = 1
    """seed of the training envs, torch and the replay sampling"""
    torch_deterministic: bool = True
    """use deterministic torch algorithms, so the same seed gives the same progress.csv"""
    cuda: bool = False
    """train on a GPU when one is present (the CPU is the tested path)"""
    threads: int = 1
    """torch CPU threads: 1 is fastest for these small networks; run two seeds side by side to use two cores"""
    output_dir: str = "runs"
    """folder that receives one sub-folder per run"""
    num_agents: int = 3
    """number of UAVs (and of targets)"""
    num_envs: int = 32
    """env copies stepped together; each copy stepping once is one env step (32 ran maddpg.py 15% faster than 16)"""
    max_steps: int = 25
    """training episode length in steps (the paper: 25); episodes are truncated, never terminated"""
    eval_episodes: int = 100
    """noise-free evaluation episodes on the fixed evaluation seed"""
    eval_max_steps: int = 100
    """evaluation episode length: longer than training so that the steps needed to reach the goal can be measured"""
    eval_num_agents: tuple[int, ...] = ()
    """other UAV counts to evaluate on, zero-shot (graph variants only: MADDPG's input size is fixed by N)"""
    eval_only: bool = False
    """skip training: evaluate the model in --checkpoint"""
    checkpoint: str = ""
    """a model.pt written by this script, for --eval-only"""
    capture_gif: bool = False
    """also write an animated GIF of the first evaluation episode next to trajectory.png (a few seconds more)"""
    # ALGO LOGIC: the algorithm's own arguments
    total_episodes: int = 80_000  # 2M env steps: 15 CPU minutes
    """training episodes, counted over all env copies (the paper: 25,000; the default fits the README's time bar)"""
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
    critic_lr: float = 1e-2
    """critic learning rate (the paper: 0.01)"""
    hidden_dim: int = 16
    """channels of the two graph-filter layers of actor and critic (the paper: 16)"""
    graph_taps: int = 3
    """K, the taps of each graph filter: tap k hears the UAVs k hops away (tap 0: the UAV itself)"""
    max_grad_norm: float = 0.5
    """gradient norm clip (MADDPG: 0.5)"""
    actor_reg: float = 1e-3
    """weight of the penalty on the actor's pre-tanh output, which keeps tanh from saturating (MADDPG: 1e-3)"""
    update_every: int = 100
    """env steps between two update rounds (MADDPG: 100); a round updates every agent's critic and actor once"""
    learning_starts: int = 25_600
    """transitions collected before the first update (MADDPG: 1024 * 25)"""
    noise_start: float = 0.3
    """std of the Gaussian exploration noise on actions at the start of training"""
    noise_end: float = 0.05
    """std of the exploration noise at the end of its linear decay"""
    noise_decay_fraction: float = 0.5
    """fraction of the training episodes over which the noise decays from noise_start to noise_end"""


# TRY NOT TO MODIFY: command-line parsing, built from the dataclass above
def fail(message):
    """Bad input ends the script with one sentence, never a traceback."""
    print(f"{os.path.basename(sys.argv[0] or VARIANT + '.py')}: error: {message}", file=sys.stderr)
    sys.exit(2)


def field_docs():
    """The docstring under each Args field, read from this file, for --help."""
    with open(__file__) as f:
        body = next(n for n in ast.parse(f.read()).body if isinstance(n, ast.ClassDef) and n.name == "Args").body
    return {a.target.id: b.value.value for a, b in zip(body, body[1:])
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)}


def parse_args(argv=None):
    """Args from the command line: --kebab-case flags, booleans as --flag / --no-flag."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], argument_default=argparse.SUPPRESS)
    parser.error = fail
    docs = field_docs()
    for field in dataclasses.fields(Args):
        flag, kind = "--" + field.name.replace("_", "-"), field.type
        help_text = f"{docs.get(field.name, '')} (default: {field.default})".replace("%", "%%")  # argparse formats help
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, help=help_text)
        elif kind == tuple[int, ...]:
            parser.add_argument(flag, type=int, nargs="*", help=help_text)
        else:
            parser.add_argument(flag, type=kind, help=help_text)
    given = as_fields(vars(parser.parse_args(argv)))  # only the flags the user typed
    args = Args(**given)
    if args.eval_only:
        args = args_from_checkpoint(args, given)
    check_args(args)
    return args


def as_fields(values):
    """Values for Args fields; lists (from nargs or JSON) become the tuples the dataclass holds."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}


def check_args(args):
    for field in dataclasses.fields(Args):
        value = getattr(args, field.name)
        if field.type is int and field.name != "seed" and value < 1:
            fail(f"--{field.name.replace('_', '-')} must be a positive integer, got {value}")
        if field.type is float and not value >= 0:
            fail(f"--{field.name.replace('_', '-')} must be non-negative, got {value}")
    if args.batch_size > args.buffer_size:
        fail(f"--batch-size {args.batch_size} is larger than --buffer-size {args.buffer_size}")
    if args.learning_starts < args.batch_size:
        fail(f"--learning-starts {args.learning_starts} must be at least --batch-size {args.batch_size}")
    if not (0 < args.tau <= 1 and args.gamma <= 1):
        fail(f"--tau must be in (0, 1] and --gamma in [0, 1], got {args.tau} and {args.gamma}")
    if any(n < 1 for n in args.eval_num_agents):
        fail(f"--eval-num-agents must be positive integers, got {list(args.eval_num_agents)}")
    if args.eval_num_agents and not SIZE_AGNOSTIC:
        fail(f"{VARIANT}.py cannot evaluate on other UAV counts: its networks' input size is fixed by --num-agents")


def args_from_checkpoint(args, given):
    """--eval-only: the checkpoint's arguments, overridden by the flags typed on the command line."""
    if not args.checkpoint:
        fail("--eval-only needs --checkpoint PATH, a model.pt written by this script")
    saved = load_checkpoint(args.checkpoint)
    known = {f.name for f in dataclasses.fields(Args)}
    merged = {**{k: v for k, v in as_fields(saved["args"]).items() if k in known}, **given}
    if not SIZE_AGNOSTIC and merged.get("num_agents") != saved["args"]["num_agents"]:
        fail(f"{args.checkpoint} was trained with {saved['args']['num_agents']} UAVs and {VARIANT}.py can only act "
             f"for that many (graph_maddpg.py can act for any number)")
    return Args(**merged)


def load_checkpoint(path):
    if not os.path.isfile(path):
        fail(f"checkpoint {path} does not exist")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain data: no code runs
    except Exception as error:  # a truncated, foreign or code-carrying file: say so in one line
        fail(f"cannot read checkpoint {path}: {error.__class__.__name__}")
    if not (isinstance(saved, dict) and "variant" in saved and isinstance(saved.get("args"), dict)
            and "num_agents" in saved["args"]):
        fail(f"{path} is not a checkpoint written by these scripts")
    if saved["variant"] != VARIANT:
        fail(f"{path} was trained by {saved['variant']}.py, not {VARIANT}.py: evaluate it with that script")
    return saved


# ALGO LOGIC: networks
class GraphFilter(nn.Module):
    """Y = sum_{k=0}^{K-1} S^k X H_k (Gama et al.): [batch, N, in] -> [batch, N, out], one weight set for all nodes."""

    def __init__(self, in_dim, out_dim, taps):
        super().__init__()
        self.taps = nn.ModuleList(nn.Linear(in_dim, out_dim, bias=k == 0) for k in range(taps))

    def forward(self, x, graph):
        out = self.taps[0](x)  # k = 0: the node's own features, so an isolated UAV still acts on what it sees
        for tap in self.taps[1:]:
            x = graph @ x  # one hop further: S [batch, N, N] @ X [batch, N, F], dense, no graph library
            out = out + tap(x)
        return out


def normalized_adjacency(adj, device):
    """S for a batch of comm graphs [batch, N, N]: each UAV averages its neighbours; an isolated UAV's row is 0."""
    adj = torch.as_tensor(adj, device=device).float()
    return adj / adj.sum(dim=-1, keepdim=True).clamp(min=1.0)  # local degree normalisation: no division by 0


class Actor(nn.Module):
    """a_i = mu(o_i, S): UAV i hears only UAVs within 2(K-1) hops of the comm graph (decentralised execution)."""

    def __init__(self, obs_dim, act_dim, hidden_dim, taps):
        super().__init__()
        self.embed = GraphFilter(obs_dim, hidden_dim, taps)
        self.core = GraphFilter(hidden_dim, hidden_dim, taps)
        self.head = nn.Linear(hidden_dim, act_dim)

    def forward(self, obs, graph):
        features = torch.relu(self.core(torch.relu(self.embed(obs, graph)), graph))  # [batch, N, hidden]
        pre_tanh = self.head(features)  # [batch, N, act_dim]
        return torch.tanh(pre_tanh), pre_tanh


class Critic(nn.Module):
    """Q_i(o_1..o_N, a_1..a_N): a graph network over nodes [o_i, a_i] of the complete graph (centralised)."""

    def __init__(self, obs_dim, act_dim, hidden_dim, taps):
        super().__init__()
        self.embed = GraphFilter(obs_dim + act_dim, hidden_dim, taps)
        self.core = GraphFilter(hidden_dim, hidden_dim, taps)
        self.head = nn.Linear(hidden_dim, 1)

    def forward(self, obs, actions):
        """obs [batch, N, obs_dim]; actions [batch, N, act_dim], or [batch, N, N, act_dim] with a joint action
        per critic (row i for Q_i). Returns [batch, N]: Q_i for each agent i."""
        batch, n = obs.shape[:2]
        rows = actions.dim() == 4  # then each row is a graph of its own, and Q_i is read at node i of row i

        def per_row(t):  # [batch, N, ...] -> [batch x N rows, N, ...] when each row is a graph of its own
            return t.unsqueeze(1).expand(batch, n, *t.shape[1:]).flatten(0, 1) if rows else t

        nodes = torch.cat([per_row(obs), actions.reshape(-1, n, actions.shape[-1])], dim=-1)  # [batch (x N), N, F]
        graph = (1.0 - torch.eye(n, device=obs.device)) / max(n - 1, 1)  # complete graph, degree-normalised
        features = torch.relu(self.core(torch.relu(self.embed(nodes, graph)), graph))  # [batch (x N), N, hidden]
        q = self.head(features).reshape(batch, -1, n)
        return q.diagonal(dim1=1, dim2=2) if rows else q[:, 0]


def make_policy(actor, device):
    """The noise-free policy that evaluation runs: act_fn(obs, info) -> actions [E, N, 3]."""

    def act_fn(obs, info):
        with torch.inference_mode():
            obs = torch.as_tensor(obs, device=device)
            actions = actor(obs, normalized_adjacency(info["adj"], device))[0]
            return actions.cpu().numpy()

    return act_fn


# TRY NOT TO MODIFY: evaluation, checkpoints and logging
def evaluate(policy_factory, args, num_agents, picture_prefix=None):
    """Noise-free episodes on the fixed evaluation seed; policy_factory() gives a fresh act_fn(obs, info)."""
    env = WargameEnv(num_agents=num_agents, num_envs=args.eval_episodes, max_steps=args.eval_max_steps)
    result = env_wargame.rollout(env, policy_factory(), env_wargame.EVAL_SEED, record_frames=bool(picture_prefix))
    stats = {"num_agents": num_agents, **env_wargame.summarize(result)}
    base = env_wargame.baselines(num_agents, episodes=args.eval_episodes, max_steps=args.eval_max_steps)
    stats["normalized_score"] = float(env_wargame.normalized_score(stats["team_return"], base))
    stats["baseline_team_return"] = {name: b["team_return"] for name, b in base.items()}
    stats["decision_ms"] = decision_ms(policy_factory(), num_agents, args.eval_max_steps)
    if picture_prefix:
        title = f"{VARIANT}, N = {num_agents}, evaluation 0"
        env_wargame.render_episode(result["frames"], picture_prefix + ".png", title=title)
        if args.capture_gif:
            env_wargame.render_episode(result["frames"], picture_prefix + ".gif", title=title)
    return stats


def decision_ms(act_fn, num_agents, steps):
    """Mean wall time of one decision for all UAVs of one env (batch of one), as the paper's Table 1 reports."""
    env = WargameEnv(num_agents=num_agents, num_envs=1, max_steps=steps)
    timings = []

    def timed(obs, info):
        start = time.perf_counter()
        actions = act_fn(obs, info)
        timings.append(time.perf_counter() - start)
        return actions

    env_wargame.rollout(env, timed, env_wargame.EVAL_SEED)
    return 1000 * float(np.mean(timings[1:]))


def save_checkpoint(path, models, args):
    """State dicts and args, written to a temporary file first so that a crash never leaves half a checkpoint."""
    state = {"variant": VARIANT, "args": dataclasses.asdict(args), **{k: m.state_dict() for k, m in models.items()}}
    torch.save(state, path + ".tmp")
    os.replace(path + ".tmp", path)


def load_models(path, models):
    saved = load_checkpoint(path)
    try:
        for name, model in models.items():
            model.load_state_dict(saved[name])
    except (KeyError, RuntimeError):
        fail(f"{path} holds networks of another shape than these arguments build")


def plot_progress(csv_path, png_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    episodes = np.array([float(r["episode"]) for r in rows])
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for ax, key, label in [(top, "team_return", "team return (training episode)"), (bottom, "success", "success")]:
        values = np.array([float(r[key]) for r in rows])
        window = max(1, len(values) // 20)
        ax.plot(episodes, values, alpha=0.3)
        ax.plot(episodes[window - 1:], np.convolve(values, np.ones(window) / window, mode="valid"))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    bottom.set_xlabel("episode")
    top.set_title(os.path.basename(os.path.dirname(csv_path)))
    fig.savefig(png_path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def write_evaluation(run_dir, args, policy_factory):
    results = evaluate(policy_factory, args, args.num_agents, picture_prefix=os.path.join(run_dir, "trajectory"))
    others = [n for n in args.eval_num_agents if n != args.num_agents]
    if others:
        results["by_num_agents"] = {str(n): evaluate(policy_factory, args, n) for n in others}
    with open(os.path.join(run_dir, "eval.json"), "w") as f:
        json.dump(results, f, indent=2)
    for n, r in [(args.num_agents, results), *((int(k), v) for k, v in results.get("by_num_agents", {}).items())]:
        steps = "never" if r["steps_to_goal_mean"] is None else f"{r['steps_to_goal_mean']:.1f}"
        print(f"eval N={n}: normalized score {r['normalized_score']:.3f}, success {r['success_rate']:.2f}, "
              f"steps to goal {steps}, return per agent {np.mean(r['return_per_agent']):.2f}, "
              f"collisions {r['collisions']:.2f}, at the end {r['target_gap_at_end']:.3f} from a target and "
              f"{r['speed_at_end']:.3f} units/s, decision {r['decision_ms']:.3f} ms")
    print(f"evaluation written to {os.path.join(run_dir, 'eval.json')}")
    return results


if __name__ == "__main__":
    # TRY NOT TO MODIFY: seeding, run folder, device
    args = parse_args()
    run_dir = os.path.join(args.output_dir, f"{args.exp_name}__{args.seed}__{int(time.time())}")
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "args.json"), "w") as f:
        json.dump(dataclasses.asdict(args), f, indent=2)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.use_deterministic_algorithms(args.torch_deterministic)
    torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.cuda and torch.cuda.is_available() else "cpu")
    env = WargameEnv(num_agents=args.num_agents, num_envs=args.num_envs, max_steps=args.max_steps, seed=args.seed)
    E, N, obs_dim, act_dim = env.num_envs, env.num_agents, env.obs_dim, env.act_dim

    # ALGO LOGIC: networks, their targets and optimizers
    actor = Actor(obs_dim, act_dim, args.hidden_dim, args.graph_taps).to(device)  # shared by all UAVs
    critic = Critic(obs_dim, act_dim, args.hidden_dim, args.graph_taps).to(device)
    target_actor, target_critic = copy.deepcopy(actor), copy.deepcopy(critic)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.actor_lr)
    critic_optimizer = torch.optim.Adam(critic.parameters(), lr=args.critic_lr)
    models = {"actor": actor, "critic": critic, "target_actor": target_actor, "target_critic": target_critic}
    policy_factory = lambda: make_policy(actor, device)  # noqa: E731

    # TRY NOT TO MODIFY: --eval-only evaluates a checkpoint and stops
    if args.eval_only:
        load_models(args.checkpoint, models)
        write_evaluation(run_dir, args, policy_factory)
        sys.exit(0)

    # ALGO LOGIC: the replay buffer, one preallocated array per field, written as a ring
    buffer = {
        "obs": np.zeros((args.buffer_size, N, obs_dim), dtype=np.float32),
        "actions": np.zeros((args.buffer_size, N, act_dim), dtype=np.float32),
        "rewards": np.zeros((args.buffer_size, N), dtype=np.float32),
        "next_obs": np.zeros((args.buffer_size, N, obs_dim), dtype=np.float32),
        "terminated": np.zeros(args.buffer_size, dtype=np.float32),
        "adj": np.zeros((args.buffer_size, N, N), dtype=bool),  # the comm graph changes every step: keep both
        "next_adj": np.zeros((args.buffer_size, N, N), dtype=bool),
    }
    buffer_pos, buffer_filled = 0, 0

    # TRY NOT TO MODIFY: the training loop's bookkeeping
    sample_rng = np.random.default_rng(args.seed)
    csv_path = os.path.join(run_dir, "progress.csv")
    csv_file = open(csv_path, "w", newline="")
    csv_writer = csv.writer(csv_file)
    csv_writer.writerow(["episode", "global_step", "team_return", *[f"return_agent_{i}" for i in range(N)],
                         "collisions", "detections", "success", "critic_loss", "actor_loss", "sps", "wall_time"])
    global_step, episodes_done, steps_since_update, gradient_steps = 0, 0, 0, 0
    critic_loss = actor_loss = torch.tensor(float("nan"))
    start_time = time.time()
    progress = tqdm(total=args.total_episodes, unit="ep", desc=VARIANT, dynamic_ncols=True)
    # Ctrl-C, `kill`, a scheduler's time limit, Ctrl-C of a run started with `&` (SIGINT ignored): each only notes
    # the signal, and training stops after the episode it is in. (A KeyboardInterrupt raised while pymunk frees a
    # space or runs a collision callback would be swallowed by cffi, and the run would go on.)
    stop_signals = []
    previous_handlers = {stop: signal.signal(stop, lambda signum, frame: stop_signals.append(signum))
                         for stop in (signal.SIGINT, signal.SIGTERM)}
    while episodes_done < args.total_episodes and not stop_signals:
        # TRY NOT TO MODIFY: a new episode in every copy (all copies share the horizon)
        obs, info = env.reset()
        episode_return, episode_collisions = np.zeros((E, N)), np.zeros(E)
        episode_detections, episode_success = np.zeros(E), np.zeros(E, dtype=bool)

        # ALGO LOGIC: this episode's exploration noise, decaying linearly
        noise_std = args.noise_end + (args.noise_start - args.noise_end) * max(
            0.0, 1.0 - episodes_done / (args.noise_decay_fraction * args.total_episodes))
        for step in range(args.max_steps):
            # ALGO LOGIC: act, with Gaussian exploration noise
            with torch.no_grad():
                actions = actor(torch.as_tensor(obs, device=device), normalized_adjacency(info["adj"], device))[0]
            actions = actions.cpu().numpy() + noise_std * sample_rng.standard_normal(actions.shape)
            actions = np.clip(actions, -1.0, 1.0).astype(np.float32)

            # TRY NOT TO MODIFY: step the world and count the episode
            next_obs, rewards, terminated, truncated, next_info = env.step(actions)
            global_step += E
            episode_return += rewards
            episode_collisions += next_info["collisions"]
            episode_detections += next_info["detected"].sum(axis=-1)
            episode_success |= next_info["success"]

            # ALGO LOGIC: store (o, a, r, o') of every copy; truncation is not termination, so keep bootstrapping
            transition = {"obs": obs, "actions": actions, "rewards": rewards, "next_obs": next_obs,
                          "terminated": terminated, "adj": info["adj"], "next_adj": next_info["adj"]}
            slots = (buffer_pos + np.arange(E)) % args.buffer_size
            for key, value in transition.items():
                buffer[key][slots] = value
            buffer_pos = (buffer_pos + E) % args.buffer_size
            buffer_filled = min(buffer_filled + E, args.buffer_size)
            obs, info = next_obs, next_info

            # ALGO LOGIC: one update round every update_every env steps, once learning_starts transitions are in
            steps_since_update = steps_since_update + E if buffer_filled >= args.learning_starts else 0
            while steps_since_update >= args.update_every:
                steps_since_update -= args.update_every
                idx = sample_rng.integers(0, buffer_filled, args.batch_size)  # one index set for all agents
                b = {key: torch.as_tensor(array[idx], device=device) for key, array in buffer.items()}
                with torch.no_grad():  # b["obs"] [batch, N, obs_dim], b["actions"] [batch, N, act_dim]
                    next_graph = normalized_adjacency(b["next_adj"], device)  # [batch, N, N]
                    next_actions = target_actor(b["next_obs"], next_graph)[0]  # [batch, N, act_dim]: a'_j, all j
                    next_q = target_critic(b["next_obs"], next_actions)  # [batch, N]
                    td_target = b["rewards"] + args.gamma * (1.0 - b["terminated"][:, None]) * next_q  # Eq. (7)
                q = critic(b["obs"], b["actions"])  # [batch, N]: Q_i(x, a_1..a_N) for each agent i
                critic_loss = F.mse_loss(q, td_target)  # Eq. (6), averaged over i: one critic serves all UAVs
                critic_optimizer.zero_grad()
                critic_loss.backward()
                nn.utils.clip_grad_norm_(critic.parameters(), args.max_grad_norm)
                critic_optimizer.step()

                # Q_i sees agent i's action from its current actor and the other agents' stored actions.
                new_actions, pre_tanh = actor(b["obs"], normalized_adjacency(b["adj"], device))  # [batch, N, act]
                own = torch.eye(N, dtype=torch.bool, device=device).view(1, N, N, 1)
                joint = torch.where(own, new_actions.unsqueeze(1), b["actions"].unsqueeze(1))  # [batch, N, N, act]
                actor_loss = -critic(b["obs"], joint).mean()  # Eq. (8)-(9): ascend Q_i through a_i
                actor_loss = actor_loss + args.actor_reg * pre_tanh.pow(2).mean()
                actor_optimizer.zero_grad()
                actor_loss.backward()
                nn.utils.clip_grad_norm_(actor.parameters(), args.max_grad_norm)
                actor_optimizer.step()
                gradient_steps += 1

                # soft target update, theta' <- tau * theta + (1 - tau) * theta'
                with torch.no_grad():
                    for net, target in [(actor, target_actor), (critic, target_critic)]:
                        for param, target_param in zip(net.parameters(), target.parameters()):
                            target_param.mul_(1.0 - args.tau).add_(args.tau * param)

        # TRY NOT TO MODIFY: one CSV row and one progress-bar update per episode of all copies
        episodes_done += E
        sps = int(global_step / (time.time() - start_time))
        csv_writer.writerow([episodes_done, global_step, f"{episode_return[:, 0].mean():.4f}",
                             *[f"{r:.4f}" for r in episode_return.mean(axis=0)],
                             f"{episode_collisions.mean():.4f}", f"{episode_detections.mean():.4f}",
                             f"{episode_success.mean():.4f}", f"{critic_loss.item():.6f}",
                             f"{actor_loss.item():.6f}", sps, f"{time.time() - start_time:.2f}"])
        csv_file.flush()
        progress.update(E)
        progress.set_postfix(team_return=f"{episode_return[:, 0].mean():.1f}",
                             success=f"{episode_success.mean():.2f}", sps=sps, updates=gradient_steps)

    # TRY NOT TO MODIFY: save what was learned (also after Ctrl-C), then evaluate it
    progress.close()
    csv_file.close()
    model_path = os.path.join(run_dir, "model.pt")
    save_checkpoint(model_path, models, args)
    plot_progress(csv_path, os.path.join(run_dir, "learning_curve.png"))
    print(f"{episodes_done} episodes, {global_step} env steps, {gradient_steps} update rounds "
          f"in {time.time() - start_time:.0f} s; run folder {run_dir}")
    for stop, handler in previous_handlers.items():  # what was learned is saved: Ctrl-C may now stop the evaluation
        signal.signal(stop, handler)
    if stop_signals:
        print(f"interrupted: model, progress.csv and learning_curve.png saved in {run_dir}; evaluate with\n"
              f"  python {VARIANT}.py --eval-only --checkpoint {model_path}")
        sys.exit(130)
    write_evaluation(run_dir, args, policy_factory)

"""R-MADDPG (Wang et al. 2020) on the UAV/radar world: Table 1's "RMADDPG" row in Wei et al. (2023).

Each UAV i has a decentralised actor a_i = mu_i(o_i, p_i) and a centralised critic Q_i(o_1..o_N,
a_1..a_N), trained by Eq. (6)-(9): N DDPG agents whose critics read every agent.
The actor carries a GRU state p_i through the episode (Eq. 5), zero when the episode starts.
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

VARIANT = "rmaddpg"
SIZE_AGNOSTIC = False  # whether one trained network acts for any number of UAVs (graph variants)
NETWORK_ARGS = ("hidden_dim",)  # Args that shape the networks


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
    total_episodes: int = 70_000
    """training episodes of all env copies (the paper: 25,000): where its curve has flattened"""
    buffer_size: int = 200_000
    """replay buffer capacity (the paper: 5e5 or 1e6): stored GRU states go stale, so 2e5"""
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
    hidden_dim: int = 64
    """width of the hidden layers of every actor and critic (MADDPG: 64)"""
    max_grad_norm: float = 0.5
    """clip of each network's global gradient norm (MADDPG's 0.5, which it applies per tensor)"""
    actor_reg: float = 1e-3
    """weight of the penalty on the actor's pre-tanh output, against saturation (MADDPG: 1e-3)"""
    actor_rnn: bool = True
    """carry the actors' GRU states through the episode (--no-actor-rnn: zero them every step)"""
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
class RecurrentActor(nn.Module):
    """mu_i, one UAV's actor: a GRU cell between two linear layers. Eq. (5), p_{t+1} = RNN(h_t,
    p_t), of the paper's features h_t and state p_t is nn.GRUCell's, in torch's letters x and h
    (so that h' = p_{t+1}):
      r = sigmoid(W_r x + U_r h),  z = sigmoid(W_z x + U_z h),  n = tanh(W_n x + r * (U_n h)),
      h' = (1 - z) * n + z * h,  each product with its bias.
    Its state is stored with each transition and replayed from there (R2D2's "stored state")."""

    def __init__(self, obs_dim, act_dim, hidden_dim, carry_state):
        super().__init__()
        self.carry_state = carry_state  # False: the state is zeroed every step, nothing remembered
        self.embed = nn.Sequential(nn.Linear(obs_dim, hidden_dim), nn.ReLU())
        self.core = nn.GRUCell(hidden_dim, hidden_dim)
        self.head = nn.Linear(hidden_dim, act_dim)

    def forward(self, obs, h):
        """o_i [batch, obs_dim], p_i [batch, hidden] -> pre-tanh a_i and p_i' = RNN(h, p_i)."""
        h = h if self.carry_state else torch.zeros_like(h)
        next_h = self.core(self.embed(obs), h)  # the next state p_{t+1} = RNN(h_t, p_t), Eq. (5)
        return self.head(next_h), next_h


class Actor(nn.Module):
    """a_i, p_i' = mu_i(o_i, p_i): N separate networks, each UAV acts on its observation and
    memory (decentralised execution)."""

    def __init__(self, num_agents, obs_dim, act_dim, hidden_dim, carry_state=True):
        super().__init__()
        self.mu = nn.ModuleList(RecurrentActor(obs_dim, act_dim, hidden_dim, carry_state)
                                for _ in range(num_agents))

    def forward(self, obs, h):
        """obs [batch, N, obs_dim], h [batch, N, hidden] -> actions, pre-tanh values, next state."""
        pre_tanh, next_h = zip(*[mu_i(obs[:, i], h[:, i]) for i, mu_i in enumerate(self.mu)])
        pre_tanh, next_h = torch.stack(pre_tanh, dim=1), torch.stack(next_h, dim=1)
        return torch.tanh(pre_tanh), pre_tanh, next_h


class Critic(nn.Module):
    """Q_i(o_1..o_N, a_1..a_N): N separate networks, each of every observation and action
    (centralised), each DDPG's critic."""

    def __init__(self, num_agents, obs_dim, act_dim, hidden_dim):
        super().__init__()
        joint_dim = num_agents * (obs_dim + act_dim)
        self.q = nn.ModuleList(nn.Sequential(
            nn.Linear(joint_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, hidden_dim),
            nn.ReLU(), nn.Linear(hidden_dim, 1)) for _ in range(num_agents))

    def forward(self, obs, actions):
        """Q_i(x, a_1..a_N) of every i: [batch, N, obs_dim], [batch, N, act_dim] -> [batch, N]."""
        return self.q_own_action(obs, actions, actions)

    def q_own_action(self, obs, stored_actions, new_actions):
        """Eq. (8)'s Q_i of every i: a_i from the current actor, the other agents' actions as
        stored."""
        x = obs.flatten(1)  # x = (o_1..o_N): [batch, N * obs_dim]
        q = []
        for i, q_i in enumerate(self.q):
            joint = torch.cat([stored_actions[:, :i], new_actions[:, i:i + 1],
                               stored_actions[:, i + 1:]], dim=1)  # a_i new, a_j stored
            q.append(q_i(torch.cat([x, joint.flatten(1)], dim=-1)))
        return torch.cat(q, dim=-1)  # [batch, N]


def make_policy(actor, device):
    """The noise-free policy that evaluation runs: act_fn(obs, info) -> actions [E, N, 3]."""
    memory = {}  # the actor's state, zero at each rollout's first step (a fresh act_fn per rollout)

    def act_fn(obs, info):
        with torch.inference_mode():
            obs = torch.as_tensor(obs, device=device)
            width = actor.mu[0].core.hidden_size
            h = memory.get("h", torch.zeros(*obs.shape[:2], width, device=device))
            actions, _, memory["h"] = actor(obs, h)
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
    actor = Actor(N, obs_dim, act_dim, args.hidden_dim, carry_state=args.actor_rnn).to(device)
    critic = Critic(N, obs_dim, act_dim, args.hidden_dim).to(device)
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
                  "critic_obs": ((N, obs_dim), np.float32),  # each o_i with every target in: x
                  "next_critic_obs": ((N, obs_dim), np.float32),
                  "terminated": ((), np.float32),
                  **{key: ((N, args.hidden_dim), np.float32)  # the actor's GRU state: in and out
                     for key in ("actor_h", "next_actor_h")}}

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
        h = torch.zeros(E, N, args.hidden_dim, device=device)  # p_i, zero at the episode's start
        for step in range(args.max_steps):
            # ALGO LOGIC: act, with Gaussian exploration noise
            with torch.no_grad():
                obs_t = torch.as_tensor(obs, device=device)
                actions, _, next_h = actor(obs_t, h)  # [E, N, act_dim], [E, N, hidden]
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
                               "next_critic_obs": next_info["critic_obs"]}.items():
                buffer[key][slots] = value
            buffer["actor_h"][slots], buffer["next_actor_h"][slots] = h.cpu(), next_h.cpu()
            buffer_pos = (buffer_pos + E) % args.buffer_size
            buffer_filled = min(buffer_filled + E, args.buffer_size)
            obs, info, h = next_obs, next_info, next_h

            # ALGO LOGIC: an update round every update_every env steps, after learning_starts
            # The equations, for each UAV i, x = (o_1..o_N) the critics' view: critic_obs, each o_j
            # with every target in (Lowe et al.'s form), u_i the actor's pre-tanh a_i; p_i and p'_i
            # the actor's GRU states stored with the transition, in and out (Algorithm 1's h, h'):
            #   y_i = r_i + gamma * Q'_i(x', a'_1..a'_N) |_{a'_j = mu'_j(o'_j, p'_j)}        Eq. (7)
            #   L(theta_i) = E_{x, a, r, x'}[(Q_i(x, a_1..a_N) - y_i)^2]                     Eq. (6)
            #   D = grad_{theta_i} mu_i(a_i | o_i, p_i) * grad_{a_i} Q_i(x, a_1..a_N)        Eq. (8)
            #   grad_{theta_i} J(mu_i) = E_{x, a ~ D}[D |_{a_i = mu_i(o_i, p_i)}]            Eq. (9)
            #     - actor_reg * grad_{theta_i} E[u_i^2] (MADDPG's code); each i's gradient clipped
            #   every policy_delay-th round, after the actor step, for every target network:
            #   theta' <- tau * theta + (1 - tau) * theta'                               Algorithm 1
            # The paper's Q_i also reads p_i; x hides nothing here, so the critic needs no memory
            if buffer_filled >= args.learning_starts:
                steps_since_update += E
            while steps_since_update >= args.update_every and not run.stop_requested():
                steps_since_update -= args.update_every
                # one minibatch for every i (Algorithm 1 and MADDPG's code draw one per agent)
                idx = sample_rng.integers(0, buffer_filled, args.batch_size)
                batch = {key: torch.as_tensor(v[idx], device=device) for key, v in buffer.items()}
                # the actors step once from the states stored with the transition (R2D2's)
                with torch.no_grad():  # obs [batch, N, obs_dim], states [batch, N, hidden]
                    next_actions, _, _ = target_actor(batch["next_obs"],
                                                      batch["next_actor_h"])  # a'_j, all j
                    next_q = target_critic(batch["next_critic_obs"], next_actions)  # [batch, N]
                    not_done = 1.0 - batch["terminated"][:, None]
                    td_target = batch["rewards"] + args.gamma * not_done * next_q  # y_i, Eq. (7)
                q = critic(batch["critic_obs"], batch["actions"])  # [batch, N]: Q_i(x, a_1..a_N)
                critic_loss = (q - td_target).pow(2).mean(0).sum()  # Eq. (6), summed over i
                critic_optimizer.zero_grad()
                critic_loss.backward()
                for q_i in critic.q:  # each UAV's critic clipped on its own
                    nn.utils.clip_grad_norm_(q_i.parameters(), args.max_grad_norm)
                critic_optimizer.step()

                # the actor and the targets every policy_delay-th round only (TD3's delayed
                # policy update): each actor step then follows a critic that moved more
                if update_rounds % args.policy_delay == 0:
                    # one step from the stored p_i: no gradient reaches what earlier steps wrote
                    # into it (the transformer's one-step BPTT does: docs/variants.md's tables)
                    new_actions, pre_tanh, _ = actor(batch["obs"],
                                                     batch["actor_h"])  # [batch, N, act_dim]
                    q_new = critic.q_own_action(batch["critic_obs"], batch["actions"],
                                                new_actions)  # Eq. (8)
                    actor_loss = -q_new.mean(dim=0).sum()  # Eq. (9): ascend each Q_i
                    actor_loss = actor_loss + args.actor_reg * pre_tanh.pow(2).mean((0, 2)).sum()
                    actor_optimizer.zero_grad()
                    actor_loss.backward()
                    for mu_i in actor.mu:  # each UAV's actor clipped on its own
                        nn.utils.clip_grad_norm_(mu_i.parameters(), args.max_grad_norm)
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

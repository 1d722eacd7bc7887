"""What the four scripts share around training: a run's folder and what it writes there.

A run folder `<output_dir>/<exp_name>__<seed>__<time>` receives args.json, progress.csv (a row per
batch of episodes, with a progress bar beside it), learning_curve.png, model.pt, eval.json and the
evaluation's pictures. Ctrl-C and SIGTERM are noted here and end training after the episode in
progress. No algorithm lives here: the replay buffer, the noise and the updates are in each script,
the rules and the score in env_wargame.py.
"""

import csv
import json
import os
import signal
import time

import numpy as np
from tqdm import tqdm

import env_wargame

PROGRESS_COLUMNS = ["episode", "global_step", "team_return", "collisions", "detections", "success",
                    "critic_loss", "actor_loss", "sps", "wall_time"]
"""progress.csv's columns; return_agent_<i> of each UAV follow team_return"""


def make_folder(output_dir, exp_name, seed, args):
    """A new run folder inside output_dir, never one that exists (two runs started in the same
    second get `__2`, ...), with args.json in it. Raises OSError when output_dir cannot hold it."""
    base = os.path.join(output_dir, f"{exp_name}__{seed}__{int(time.time())}")
    os.makedirs(output_dir, exist_ok=True)
    run_dir, attempt = base, 1
    while True:
        try:
            os.mkdir(run_dir)  # atomic: of two runs racing for one name, one gets it
            break
        except FileExistsError:
            attempt += 1
            run_dir = f"{base}__{attempt}"
    with open(os.path.join(run_dir, "args.json"), "w") as f:
        json.dump(args, f, indent=2)
    return run_dir


class RunLog:
    """A training run's progress.csv, its progress bar, and its stop: Ctrl-C and `kill` (SIGINT,
    SIGTERM: a scheduler's time limit too) only note themselves here, and the script stops after
    the episode in progress (an exception raised inside pymunk's C callbacks would be lost, and the
    run would go on)."""

    def __init__(self, run_dir, variant, num_agents, total_episodes, done_before=(0, 0, 0)):
        """done_before: (episodes, env steps, update rounds) of the run this one resumes."""
        self.path, self.start = os.path.join(run_dir, "progress.csv"), time.time()
        self.start_step = done_before[1]
        self.file = open(self.path, "w", newline="")
        self.writer = csv.writer(self.file)
        returns = [f"return_agent_{i}" for i in range(num_agents)]
        self.writer.writerow(PROGRESS_COLUMNS[:3] + returns + PROGRESS_COLUMNS[3:])
        self.bar = tqdm(total=total_episodes, initial=done_before[0], unit="ep", desc=variant,
                        dynamic_ncols=True)
        self.stop_signals = []  # the signals received, in order

        def note(signum, frame):
            self.stop_signals.append(signum)

        stops = (signal.SIGINT, signal.SIGTERM)
        self.handlers = {stop: signal.signal(stop, note) for stop in stops}

    def row(self, episodes, global_step, returns, collisions, detections, success, losses,
            update_rounds):
        """returns [E, N], collisions, detections and success [E]: the episodes just ended."""
        wall = time.time() - self.start
        sps, team_return = int((global_step - self.start_step) / wall), returns[:, 0].mean()
        self.writer.writerow([episodes, global_step, f"{team_return:.4f}",
                              *[f"{r:.4f}" for r in returns.mean(axis=0)],
                              f"{collisions.mean():.4f}", f"{detections.mean():.4f}",
                              f"{success.mean():.4f}", *[f"{loss.item():.6f}" for loss in losses],
                              sps, f"{wall:.2f}"])
        self.file.flush()
        self.bar.update(episodes - self.bar.n)
        self.bar.set_postfix(team_return=f"{team_return:.1f}", success=f"{success.mean():.2f}",
                             sps=sps, updates=update_rounds)

    def close(self):
        """Close the file and the bar, and give Ctrl-C back its usual meaning."""
        self.bar.close()
        self.file.close()
        for stop, handler in self.handlers.items():
            signal.signal(stop, handler)


def plot_progress(csv_path, png_path):
    """The learning curve of a script's progress.csv: team return and success per episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    episodes = np.array([float(r["episode"]) for r in rows])
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for ax, key, label in [(top, "team_return", "team return (training episode)"),
                           (bottom, "success", "success")]:
        values = np.array([float(r[key]) for r in rows])
        window = max(1, len(values) // 20)
        if rows:  # a run stopped in its first episodes has an empty curve, and says so
            ax.plot(episodes, values, alpha=0.3)
            ax.plot(episodes[window - 1:], np.convolve(values, np.ones(window) / window, "valid"))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    bottom.set_xlabel("episode")
    title = os.path.basename(os.path.dirname(csv_path))
    top.set_title(title if rows else f"{title}: no episode finished")
    fig.savefig(png_path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def evaluate(run_dir, policy_factory, args, variant):
    """A script's evaluation (env_wargame.evaluate) at args.num_agents and at each of
    args.eval_num_agents: eval.json, a printed line each, the first episode's trajectory.png
    (trajectory_N6.png for 6 UAVs, ...) and, with args.capture_gif, trajectory.gif at the
    training N."""
    results = {}
    for n in dict.fromkeys([args.num_agents, *args.eval_num_agents]):
        results[n], frames = env_wargame.evaluate(policy_factory, n, args.eval_episodes,
                                                  args.eval_max_steps, record_frames=True,
                                                  reward=args.reward)
        name = os.path.join(run_dir, "trajectory" + ("" if n == args.num_agents else f"_N{n}"))
        pictures = [name + ".png"] + [name + ".gif"] * (args.capture_gif and n == args.num_agents)
        for path in pictures:
            env_wargame.render_episode(frames, path, title=f"{variant}, N = {n}, episode 0")
        print(describe(results[n]))
    evaluation = results.pop(args.num_agents)
    evaluation["by_num_agents"] = {str(n): r for n, r in results.items()}
    evaluation["init_from"] = args.init_from  # the run this one trained on from: a chain to trace
    with open(os.path.join(run_dir, "eval.json"), "w") as f:
        json.dump(evaluation, f, indent=2)
    print(f"evaluation written to {os.path.join(run_dir, 'eval.json')}")
    return evaluation


def describe(stats):
    """One printed line for an evaluation."""
    steps = "never" if stats["steps_to_goal_mean"] is None else f"{stats['steps_to_goal_mean']:.1f}"
    return (f"eval N={stats['num_agents']}: normalized score {stats['normalized_score']:.3f}, "
            f"success {stats['success_rate']:.2f}, steps to goal {steps}, targets covered "
            f"{stats['coverage_at_end']:.2f} at the end ({stats['coverage_mean']:.2f} on average), "
            f"return per agent {np.mean(stats['return_per_agent']):.2f}, collisions "
            f"{stats['collisions']:.2f}, at the end {stats['target_gap_at_end']:.3f} from a target "
            f"and {stats['speed_at_end']:.3f} units/s, decision {stats['decision_ms']:.3f} ms")


def memory_bytes():
    """This machine's physical memory, infinite where the system does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # Windows has no sysconf
        return float("inf")

"""What the four scripts share around training: the rules of their Args, their checkpoints, a run's
folder and what it writes there.

A run folder `<output_dir>/<exp_name>__<seed>__<time>` receives args.json, progress.csv (a row per
batch of episodes, with a progress bar beside it), learning_curve.png, model.pt, eval.json and the
evaluation's pictures. Ctrl-C and SIGTERM are noted here and end training after the episode in
progress. No algorithm lives here: the replay buffer, the noise and the updates are in each script,
the rules and the score in env_wargame.py.
"""

import csv
import dataclasses
import json
import math
import os
import re
import signal
import sys
import time

import numpy as np
import torch
from tqdm import tqdm

import env_wargame

PROGRESS_COLUMNS = ["episode", "global_step", "team_return", "collisions", "detections", "success",
                    "critic_loss", "actor_loss", "sps", "wall_time"]
"""progress.csv's columns; return_agent_<i> of each UAV follow team_return"""


def requirement(name, kind, value):
    """What an Args field of the scripts must hold, or None when `value` does (`not ... >=` also
    catches NaN): the command line's rules, the same for every script and for the values a
    checkpoint brings."""
    if kind is bool:
        return None if type(value) is bool else "true or false"
    if kind is str and name == "exp_name":  # the name of a folder inside --output-dir
        plain = type(value) is str and re.fullmatch(r"[\w.-]+", value) and value.strip(".")
        return None if plain else "a plain folder name (letters, digits, '_', '-', '.')"
    if kind is str and name == "reward":
        return None if value in env_wargame.REWARDS else f"one of {', '.join(env_wargame.REWARDS)}"
    if kind is str:
        return None if type(value) is str else "a string"
    if kind == tuple[int, ...]:
        plain = type(value) is tuple and all(type(n) is int and n >= 1 for n in value)
        return None if plain else "positive integers"
    if kind is int and name == "seed":  # what numpy and torch both take
        return None if type(value) is int and 0 <= value < 2**32 else "an integer in [0, 2**32)"
    if kind is int:
        return None if type(value) is int and value >= 1 else "a positive integer"
    if not (type(value) in (int, float) and math.isfinite(value) and value >= 0):
        return "a finite non-negative number"
    if name in ("tau", "noise_decay_fraction") and not 0 < value <= 1:  # they divide or mix
        return "in (0, 1]"
    return "in [0, 1]" if name == "gamma" and value > 1 else None


def refuse(variant, message):
    """Bad input ends a script with one sentence and exit status 2, never a traceback."""
    print(f"{variant}.py: error: {message}", file=sys.stderr)
    sys.exit(2)


WORLD_BEFORE_ITS_OPTIONS = {"reward": "eq10", "share_covered": False, "target_report_every": 1}
"""the world a checkpoint written before these Args fields existed was trained on"""


def load_checkpoint(path, variant, models=None):
    """A model.pt of this variant's script: its args, and the state dicts loaded into `models`
    (networks, optimizers) when given. Anything else ends the script with one sentence."""
    if not os.path.isfile(path):
        refuse(variant, f"checkpoint {path} does not exist")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)  # no code in it runs
    except Exception as error:  # a truncated, foreign or code-carrying file: say so in one line
        refuse(variant, f"cannot read checkpoint {path}: {error.__class__.__name__}")
    done = saved.get("trained_for") if isinstance(saved, dict) else None  # episodes, steps, rounds
    if not (isinstance(saved, dict) and isinstance(saved.get("args"), dict)
            and "num_agents" in saved["args"] and "variant" in saved
            and isinstance(done, (list, tuple)) and len(done) == 3
            and all(type(n) is int and n >= 0 for n in done)):
        refuse(variant, f"{path} is not a checkpoint written by these scripts")
    saved["args"] = WORLD_BEFORE_ITS_OPTIONS | saved["args"]  # an older checkpoint: its world
    if saved["variant"] != variant:
        refuse(variant, f"{path} was trained by {saved['variant']}.py, not {variant}.py: use "
                        "that script")
    try:
        for name, model in (models or {}).items():
            model.load_state_dict(saved[name])
    except (KeyError, RuntimeError):
        refuse(variant, f"{path} holds networks of another shape than these arguments build")
    return saved


def make_run_folder(args, variant):
    """A new <output_dir>/<exp_name>__<seed>__<time> with args.json, made once every check has
    passed, so that a refused command leaves nothing behind; a folder that cannot be made ends the
    script with one sentence."""
    try:
        return make_folder(args.output_dir, args.exp_name, args.seed, dataclasses.asdict(args))
    except OSError as error:
        refuse(variant, f"--output-dir {args.output_dir} cannot hold a run folder: "
                        f"{error.strerror or error}")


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
                                                  reward=args.reward,
                                                  share_covered=args.share_covered,
                                                  target_report_every=args.target_report_every)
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

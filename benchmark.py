"""Reproduce the paper's experiments on this world: Table 1's rows over seeds and UAV counts, then plots and a table.

Each run is one of the scripts, called with its normal command line, in a subprocess of its own:

    python benchmark.py                                # every Table 1 row, seeds 1 2 3, on 3 UAVs
    python benchmark.py --variants MADDPG Graph --num-agents 3 6 9
    python benchmark.py --quick                        # a tiny sweep: the whole pipeline in a couple of minutes
    python benchmark.py --print-commands > jobs.txt    # one command per run, for a Slurm array or GNU parallel

A run whose eval.json exists is skipped, so an interrupted sweep resumes where it stopped; a run that fails is
reported with its log and the others go on. Plots and the table are made from whatever runs have finished.
"""

import argparse
import concurrent.futures
import csv
import glob
import json
import os
import shlex
import subprocess
import sys

import numpy as np
from tqdm import tqdm

import env_wargame

ROOT = os.path.dirname(os.path.abspath(__file__))
ZERO_SHOT = ["--eval-num-agents", "6", "9"]
VARIANTS = {  # the rows of Table 1: a script and its flags
    "MADDPG": ("maddpg", []),
    "RMADDPG": ("rmaddpg", []),
    "Graph": ("graph_maddpg", ZERO_SHOT),
    "GT on critic": ("graph_transformer_maddpg", ["--no-actor-transformer", *ZERO_SHOT]),
    "GT on actor": ("graph_transformer_maddpg", ["--no-critic-transformer", *ZERO_SHOT]),
    "GT on critic and actor": ("graph_transformer_maddpg", ZERO_SHOT),
}
QUICK = ["--total-episodes", "64", "--learning-starts", "256", "--batch-size", "64", "--buffer-size", "2000",
         "--update-every", "50", "--eval-episodes", "4", "--eval-max-steps", "20"]
"""a budget that still makes update rounds, for tests and for a first look at the pipeline"""
FIGURES = {  # the paper's groupings of its reward curves (Figures 4 and 5)
    "curves_rnn_graph_gt.png": ["RMADDPG", "Graph", "GT on critic and actor"],
    "curves_gt_placement.png": ["GT on actor", "GT on critic", "GT on critic and actor"],
    "curves_maddpg_rmaddpg_gt.png": ["MADDPG", "RMADDPG", "GT on critic and actor"],
}


def slug(variant):
    return variant.lower().replace(" ", "_")


def run_folder(args, variant, num_agents, seed):
    return os.path.join(args.output_dir, "runs", f"{slug(variant)}__n{num_agents}__s{seed}")


def command(args, variant, num_agents, seed, python=sys.executable):
    script, flags = VARIANTS[variant]
    if num_agents != 3:  # zero-shot columns come from the runs trained on 3 UAVs
        flags = [f for f in flags if f not in ZERO_SHOT]
    return [python, f"{script}.py", *flags, "--num-agents", str(num_agents), "--seed", str(seed),
            "--exp-name", slug(variant), "--output-dir", run_folder(args, variant, num_agents, seed),
            *(QUICK if args.quick else [])]


def finished(folder):
    """The run's folder (the script's own sub-folder) once its eval.json exists, else None."""
    done = sorted(glob.glob(os.path.join(folder, "*", "eval.json")))
    return os.path.dirname(done[-1]) if done else None


def run(args, variant, num_agents, seed):
    folder = run_folder(args, variant, num_agents, seed)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "log.txt"), "w") as log:
        code = subprocess.run(command(args, variant, num_agents, seed), cwd=ROOT, stdout=log, stderr=log).returncode
    return variant, num_agents, seed, code


def sweep(args, plan):
    todo = [p for p in plan if finished(run_folder(args, *p)) is None]
    print(f"{len(plan)} runs: {len(plan) - len(todo)} finished before, {len(todo)} to run on {args.workers} workers")
    failed = []
    with concurrent.futures.ThreadPoolExecutor(args.workers) as pool:
        jobs = [pool.submit(run, args, *p) for p in todo]
        for job in tqdm(concurrent.futures.as_completed(jobs), total=len(jobs), unit="run", desc="benchmark"):
            variant, num_agents, seed, code = job.result()
            if code != 0:
                log = os.path.join(run_folder(args, variant, num_agents, seed), "log.txt")
                failed.append(f"{variant}, N = {num_agents}, seed {seed}: exit code {code}, log in {log}")
    for line in failed:
        print(f"failed: {line}")
    return failed


# ---------------------------------------------------------------------- the table
def mean_std(values, digits=2):
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def load_runs(args, variant, num_agents, seeds):
    """(eval.json, last progress.csv row) of every finished run of this row at this N."""
    runs = []
    for seed in seeds:
        folder = finished(run_folder(args, variant, num_agents, seed))
        if folder:
            with open(os.path.join(folder, "eval.json")) as f, open(os.path.join(folder, "progress.csv")) as g:
                runs.append((json.load(f), list(csv.DictReader(g))[-1]))
    return runs


def steps_cell(evaluations):
    """Mean ± std over seeds of the steps to reach the goal, with the success fraction."""
    if not evaluations:
        return "-"
    steps = mean_std([e["steps_to_goal_mean"] for e in evaluations], 1)
    return f"{steps} ({np.mean([e['success_rate'] for e in evaluations]):.2f})"


def table(args, variants, seeds):
    head = ("| row | return per agent 1 / 2 / 3 (N = 3) | steps to goal, N = 3 | N = 6 | N = 9 | score (N = 3) "
            "| decision ms | training s | env-steps/s |")
    lines = [head, "|" + "---|" * 9]
    for variant in variants:
        at_three = load_runs(args, variant, 3, seeds)
        evaluations = [e for e, _ in at_three]
        returns = " / ".join(mean_std([e["return_per_agent"][i] for e in evaluations], 1) for i in range(3)) \
            if evaluations else "-"
        cells = [variant, returns, steps_cell(evaluations)]
        for n in (6, 9):
            trained = steps_cell([e for e, _ in load_runs(args, variant, n, seeds)])
            zero_shot = steps_cell([e["by_num_agents"][str(n)] for e in evaluations
                                    if str(n) in e.get("by_num_agents", {})])
            cells.append(f"{trained} trained, {zero_shot} zero-shot" if zero_shot != "-" else trained)
        cells += [mean_std([e["normalized_score"] for e in evaluations], 3),
                  mean_std([e["decision_ms"] for e in evaluations], 3),
                  mean_std([float(row["wall_time"]) for _, row in at_three], 0),
                  mean_std([float(row["sps"]) for _, row in at_three], 0)]
        lines.append("| " + " | ".join(cells) + " |")
    episodes, max_steps = (4, 20) if args.quick else (100, 100)
    for name in ("oracle", "random"):
        base = {n: env_wargame.baselines(n, episodes=episodes, max_steps=max_steps)[name] for n in (3, 6, 9)}
        returns = " / ".join(f"{r:.1f}" for r in base[3]["return_per_agent"])
        steps = [steps_cell([base[n]]) for n in (3, 6, 9)]
        score = 1.0 if name == "oracle" else 0.0  # the two ends of the normalised scale
        lines.append(f"| {name} | {returns} | {' | '.join(steps)} | {score:.3f} | - | - | - |")
    return "\n".join(lines)


# ---------------------------------------------------------------------- the curves
def plot_curves(args, seeds, path, variants):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for variant in variants:
        curves = []
        for seed in seeds:
            folder = finished(run_folder(args, variant, 3, seed))
            if folder:
                with open(os.path.join(folder, "progress.csv")) as f:
                    rows = list(csv.DictReader(f))
                curves.append((np.array([float(r["episode"]) for r in rows]),
                               np.array([float(r["team_return"]) for r in rows])))
        if not curves:
            continue
        grid = np.linspace(0, min(x[-1] for x, _ in curves), 100)
        values = np.stack([np.interp(grid, x, y) for x, y in curves])  # [seeds, 100]
        mean, std = values.mean(axis=0), values.std(axis=0)
        ax.plot(grid, mean, label=f"{variant} ({len(curves)} seeds)")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
    if ax.lines:  # nothing is drawn for a grouping none of whose rows has run
        ax.set_xlabel("training episode")
        ax.set_ylabel("team return of a training episode (N = 3)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="ROW",
                        help=f"rows of Table 1 to run, of: {', '.join(VARIANTS)}")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--num-agents", nargs="+", type=int, default=[3], help="UAV counts to train on")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="runs side by side (one core each)")
    parser.add_argument("--output-dir", default="benchmark", help="runs, plots and the table go here")
    parser.add_argument("--quick", action="store_true", help="a tiny budget per run: the pipeline, not results")
    parser.add_argument("--print-commands", action="store_true", help="print one command line per run and stop")
    args = parser.parse_args(argv)
    if args.workers < 1 or min(args.num_agents) < 1:
        parser.error("--workers and --num-agents must be positive")
    plan = [(v, n, s) for v in args.variants for n in args.num_agents for s in args.seeds]
    if args.print_commands:
        for p in plan:
            print(shlex.join(command(args, *p, python="python")))
        return 0
    failed = sweep(args, plan)
    for name, variants in FIGURES.items():
        plot_curves(args, args.seeds, os.path.join(args.output_dir, name), [v for v in variants if v in args.variants])
    text = table(args, args.variants, args.seeds)
    with open(os.path.join(args.output_dir, "table.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    print(f"table and curves written to {args.output_dir}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

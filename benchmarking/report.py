"""RESULTS.md: how it was made, Table 1 on this world and the paper's, the claims checked, and the
curves of training return (the paper's Figures 4-5); the reading below its mark is kept as written.
"""

import datetime
import importlib.metadata
import os
import platform
import shlex
import shutil

import numpy as np

from benchmarking.claims import check_claims
from benchmarking.rows import (CURRICULUM, FAR_NUM_AGENTS, MEMORY_WORLD, TABLE_1,
                               evaluation_budget, finished, run_folder)
from benchmarking.sweep import binned
from benchmarking.tables import read_progress, short_table
from training_run import write_text

# Wei et al. 2023, Table 1, on their closed simulator: reward per agent, steps at N = 3 / 6 / 9, ms
PAPER_TABLE_1 = {"MADDPG": ("-0.775", "400 / 1000+ / 1000+", "0.225"),
                 "RMADDPG": ("3.318", "300 / 600 / 900", "2.236"),
                 "Graph": ("-2.186", "500 / 1000+ / 1000+", "14.082"),
                 "GT on critic": ("-2.271", "170 / 300 / 650", "13.794"),
                 "GT on actor": ("-1.543", "120 / 250 / 500", "14.463"),
                 "GT on critic and actor": ("6.629", "15 / 25 / 55", "14.557")}
MEMORY_EPISODE = "GT on critic and actor, memory world"
"""the row whose first seed's episode picture the memory section shows"""
READING_MARK = ("<!-- Below this line the file is written by hand; benchmark.py --results keeps"
                " it. -->")
FIGURES = {  # the paper's groupings of its reward curves (Figures 4 and 5)
    "curves_rnn_graph_gt.png": ["RMADDPG", "Graph", "GT on critic and actor"],
    "curves_gt_placement.png": ["GT on actor", "GT on critic", "GT on critic and actor"],
    "curves_maddpg_rmaddpg_gt.png": ["MADDPG", "RMADDPG", "GT on critic and actor"],
    "curves_controlled.png": ["GT script, graph filters", "GT script, no RNN",
                              "GT on critic and actor"],
}


def machine():
    """The CPU, its cores and the versions that made the numbers."""
    cpu = platform.processor() or platform.machine()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f
                        if line.startswith("model name")), cpu)
    versions = ", ".join(f"{p} {importlib.metadata.version(p)}"
                         for p in ("torch", "numpy", "pymunk"))
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {versions}"


def write_results(args, plan, text, memory_text, argv):
    """The report at args.results, its plots copied beside it into results/."""
    folder = os.path.join(os.path.dirname(os.path.abspath(args.results)), "results")
    os.makedirs(folder, exist_ok=True)
    plots = [name for name in FIGURES if os.path.exists(os.path.join(args.output_dir, name))]
    for name in plots:
        shutil.copy(os.path.join(args.output_dir, name), os.path.join(folder, name))
    # an episode of the memory world: where each UAV was when the targets were reported
    memory_run = finished(run_folder(args, MEMORY_EPISODE, 3, args.seeds[0]))
    episode = memory_run and os.path.join(memory_run, "trajectory.png")
    picture, kept = "", os.path.join(folder, "memory_episode.png")
    if episode and os.path.exists(episode):
        shutil.copy(episode, kept)
    if memory_run and os.path.exists(kept):  # a run restored from the records: its picture stays
        picture = (f"\n![an episode of {MEMORY_EPISODE}, seed {args.seeds[0]}]"
                   "(results/memory_episode.png)\n")
    done = [finished(run_folder(args, *p)) for p in plan]  # of today's Args: their folders' hash
    today = "(each with its row's Args of today's scripts,"
    times = sorted(os.path.getmtime(os.path.join(d, "eval.json")) for d in done if d)
    when = [datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")
            for t in times]
    episodes, horizon = evaluation_budget(args)
    stage = " ".join(CURRICULUM[:CURRICULUM.index("--eval-num-agents")])  # its training flags
    far = ", ".join(map(str, FAR_NUM_AGENTS))
    paper = "\n".join(f"| {row} | {reward} | {steps} | {ms} |"
                      for row, (reward, steps, ms) in PAPER_TABLE_1.items())
    kept = "## Reading\n\nNot written yet for this sweep.\n"
    scale_seeds = args.seeds[: args.seeds_at_scale]
    scale_note = (f" The runs trained on more than 3 UAVs are of seed "
                  f"{', '.join(map(str, scale_seeds))} only (`--seeds-at-scale`)."
                  if scale_seeds != args.seeds and set(args.num_agents) != {3} else "")
    if os.path.exists(args.results):
        with open(args.results) as f:
            kept = f.read().partition(READING_MARK + "\n")[2] or kept
    report = f"""# Results: the paper's Table 1 and Figures 4-5 on this world

Written by `python benchmark.py {shlex.join(argv)}` from {len(times)} of {len(plan)} planned runs
{today} {f"finished between {when[0]} and {when[-1]} UTC)" if when else "none finished yet)"} on
{machine()}, one thread each.

Every number is from the scripts' own noise-free evaluation: {episodes} fixed episodes of {horizon}
steps on `EVAL_SEED`, never a training seed. Cells are mean ± std over seeds (population std). The
reward is shared, so the three "return per agent" figures are the same team return. Steps to goal
are over the episodes that covered every target, followed by the fraction of episodes that did. At
N = 6 and 9, MADDPG and RMADDPG trained on N from scratch; a graph row's "3 → 6 UAVs" is its
network trained on 3 UAVs, then on 6 ({stage}), and "zero-shot" its network
trained on 3 run as it is; at N = {far}, its 6-UAV network runs as it is. The score is
`(R - R_random) / (R_oracle - R_random)` against the
baselines at that N.{scale_note}

## Table 1 on this world

{text}

In short (means over seeds; the README's table):

{short_table(args, [v for v in args.variants if v in TABLE_1], args.seeds)}

## When memory matters

The rows of the paper's two RNN claims again, on 3 UAVs, where the targets reach the observations
every 25 steps only (`{' '.join(MEMORY_WORLD)}`; docs/memory.md), beside the same
rows on the default world. The score's oracle sees every target: a full-information bar.

{memory_text}
{picture}
## Table 1 of the paper (Wei et al. 2023, their closed simulator)

Average reward per agent, average steps to reach the goal at 3 / 6 / 9 agents, decision time per
step in ms. Their world and reward scale differ from this one, so only orderings compare.

| row | reward per agent | steps to goal, N = 3 / 6 / 9 | decision ms |
|---|---|---|---|
{paper}

## The paper's claims, checked on this world

Computed from the runs above. Steps here count a failed episode as the whole horizon of {horizon}
steps, as the paper's "1000+" does, so rows that all fail tie at the horizon ("not decided").
"Within the seeds' spread": the gap between the means is smaller than the sum of their std. Each
claim names what its rows differ in: where the paper's rows differ in several things at once, a
controlled pair of rows of the transformer script (one flag apart) reads the claim on one of them.

{check_claims(args, args.seeds)}

## Curves (Figures 4-5 of the paper): training team return, mean ± std over seeds, N = 3

{chr(10).join(f"![{name}](results/{name})" for name in plots)}

{READING_MARK}
{kept}"""
    write_text(args.results, report)


def training_curve(rows):
    """A run's progress rows as the plots draw them, (episodes, team returns): binned, as its
    record keeps them, so that a plot drawn off its record on a fresh clone is the one drawn
    here."""
    rows = binned(rows)
    return [np.array([float(r[key]) for r in rows]) for key in ("episode", "team_return")]


def plot_curves(args, seeds, path, variants):
    """Training team return on 3 UAVs, mean ± std over seeds, a line per row; nothing is drawn for
    a grouping none of whose rows has run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for variant in variants:
        folders = [finished(run_folder(args, variant, 3, seed)) for seed in seeds]
        curves = [training_curve(read_progress(folder)) for folder in folders if folder]
        if not curves:
            continue
        grid = np.linspace(0, min(x[-1] for x, _ in curves), 100)
        values = np.stack([np.interp(grid, x, y) for x, y in curves])  # [seeds, 100]
        mean, std = values.mean(axis=0), values.std(axis=0)
        ax.plot(grid, mean, label=f"{variant} ({len(curves)} seeds)")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
    if ax.lines:
        ax.set_xlabel("training episode")
        ax.set_ylabel("team return of a training episode (N = 3)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)

"""Reproduce the paper's experiments on this world: Table 1's rows over seeds and UAV counts, then
plots and a table.

Each run is one of the scripts, called with its normal command line, in a subprocess of its own:

    python benchmark.py                                # every Table 1 row, seeds 1 2 3, on 3 UAVs
    python benchmark.py --results RESULTS.md           # the same, and RESULTS.md with its plots
    python benchmark.py --variants MADDPG Graph --num-agents 3 6 9
    python benchmark.py --num-agents 3 6 9 --seeds-at-scale 1   # seeds 1-3 on 3 UAVs, 1 at scale
    python benchmark.py --quick                        # a tiny sweep: the pipeline in two minutes
    python benchmark.py --print-commands | parallel -j 2  # GNU parallel, then --report-only
    python benchmark.py --print-sbatch > sweep.sbatch  # a Slurm array job, then --report-only
    python benchmark.py --re-evaluate --results RESULTS.md  # finished models evaluated again
    python benchmark.py --update-cost --num-agents 3 6 9    # an update round's cost, no training

At scale, MADDPG and R-MADDPG train on each N from scratch. A graph row trained from scratch on 6
or 9 UAVs never covered every target, so it takes the README's curriculum instead: its 3-UAV network
of the same seed trained on 6 UAVs, evaluated on 6 and 9; a sweep runs it once that 3-UAV run is
done, and --print-commands prints it only then. A run whose eval.json exists is skipped, so an
interrupted sweep resumes where it stopped; a run that fails is reported with its log and the others
go on. A run in progress in another sweep on this machine is left to it. Plots and the table are
made from whatever runs have finished.
"""

import argparse
import ast
import concurrent.futures
import csv
import dataclasses
import datetime
import functools
import glob
import importlib.metadata
import json
import os
import platform
import runpy
import shlex
import shutil
import subprocess
import sys
import tempfile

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
    # the controlled rows: each one flag of the transformer script away from the full method
    "GT script, graph filters": (
        "graph_transformer_maddpg",
        ["--no-actor-transformer", "--no-critic-transformer", *ZERO_SHOT],
    ),
    "GT script, no RNN": ("graph_transformer_maddpg", ["--no-rnn", *ZERO_SHOT]),
}
GRAPH_SCRIPTS = ("graph_maddpg", "graph_transformer_maddpg")
"""the scripts whose networks act for any N: at scale their rows run the curriculum"""
CURRICULUM_NUM_AGENTS = 6
CURRICULUM = "--total-episodes 24000 --noise-start 0.05 --eval-num-agents 3 9".split()
"""a graph row at scale (README, More UAVs): on 6 UAVs from its 3-UAV run, with little noise"""
QUICK = (
    "--no-capture-gif --total-episodes 64 --learning-starts 256 --batch-size 64"
    " --buffer-size 2000 --update-every 50 --eval-episodes 4 --eval-max-steps 20"
).split()
"""a budget that still makes update rounds, for tests and for a first look at the pipeline"""
# Wei et al. 2023, Table 1, on their closed simulator: reward per agent, steps at N = 3 / 6 / 9, ms
PAPER_TABLE_1 = {
    "MADDPG": ("-0.775", "400 / 1000+ / 1000+", "0.225"),
    "RMADDPG": ("3.318", "300 / 600 / 900", "2.236"),
    "Graph": ("-2.186", "500 / 1000+ / 1000+", "14.082"),
    "GT on critic": ("-2.271", "170 / 300 / 650", "13.794"),
    "GT on actor": ("-1.543", "120 / 250 / 500", "14.463"),
    "GT on critic and actor": ("6.629", "15 / 25 / 55", "14.557"),
}
RUNNING = "running.pid"
"""a run's marker while its process lives: `host pid`, so that a second sweep leaves it alone"""
RECORDS = "runs.json"
"""beside RESULTS.md's plots: what the report reads of each finished run. Run folders are not
committed, so a sweep on a fresh clone restores its finished runs from here and resumes"""
RECORDED_COLUMNS = ("episode", "team_return", "wall_time", "sps")
"""the progress.csv columns that the curves and the table read, kept at most 200 rows a run"""
READING_MARK = (
    "<!-- Below this line the file is written by hand; benchmark.py --results keeps it. -->"
)
FIGURES = {  # the paper's groupings of its reward curves (Figures 4 and 5)
    "curves_rnn_graph_gt.png": ["RMADDPG", "Graph", "GT on critic and actor"],
    "curves_gt_placement.png": ["GT on actor", "GT on critic", "GT on critic and actor"],
    "curves_maddpg_rmaddpg_gt.png": ["MADDPG", "RMADDPG", "GT on critic and actor"],
    "curves_controlled.png": [
        "GT script, graph filters",
        "GT script, no RNN",
        "GT on critic and actor",
    ],
}


def evaluation_budget(args):
    """(episodes, steps) of the scripts' evaluation: theirs by default, the quick budget's with
    --quick."""
    return (4, 20) if args.quick else (100, 100)


def slug(variant):
    return variant.lower().replace(",", "").replace(" ", "_")


def run_folder(args, variant, num_agents, seed):
    return os.path.join(args.output_dir, "runs", f"{slug(variant)}__n{num_agents}__s{seed}")


def script_defaults(script, *names):
    """The defaults of these Args fields of a script, read from its source (sized for 3 UAVs)."""
    with open(os.path.join(ROOT, f"{script}.py")) as f:
        tree = ast.parse(f.read())
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args").body
    return {
        a.target.id: ast.literal_eval(a.value)
        for a in body
        if isinstance(a, ast.AnnAssign) and a.target.id in names
    }


@functools.cache
def training_args(variant):
    """The Args a row trains with on 3 UAVs, as its script's own parse_args reads its flags (the
    evaluation's fields and the run's name left out)."""
    script, flags = VARIANTS[variant]
    parse_args = runpy.run_path(os.path.join(ROOT, f"{script}.py"), run_name=script)["parse_args"]
    values = dataclasses.asdict(parse_args(flags))
    return {k: v for k, v in values.items() if k != "exp_name" and not k.startswith("eval_")}


def args_apart(variant, other):
    """The Args that two rows train with differently, `name this against that`, for the fields of
    both scripts."""

    def text(value):
        return (
            f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)
        )

    mine, theirs = training_args(variant), training_args(other)
    apart = [
        f"{name} {text(mine[name])} against {text(theirs[name])}"
        for name in sorted(mine.keys() & theirs.keys())
        if mine[name] != theirs[name]
    ]
    return ", ".join(apart) or "none"


def curriculum(variant):
    """Whether this row's runs at scale start from its 3-UAV networks."""
    return VARIANTS[variant][0] in GRAPH_SCRIPTS


def counts_at_scale(variant, num_agents):
    """The UAV counts other than 3 that this row trains on, when `num_agents` asks for scale."""
    at_scale = [n for n in num_agents if n != 3]
    return [CURRICULUM_NUM_AGENTS] if at_scale and curriculum(variant) else at_scale


def starts_from(args, variant, num_agents, seed):
    """The model.pt a run starts from: None for a run from scratch, "" while its 3-UAV run has not
    finished."""
    if num_agents == 3 or not curriculum(variant):
        return None
    return model_of(run_folder(args, variant, 3, seed)) or ""


def model_of(folder):
    """A finished run's model.pt, or None (not finished, or restored from the records without
    it)."""
    done = finished(folder)
    model = done and os.path.join(done, "model.pt")
    return model if model and os.path.isfile(model) else None


def command(args, variant, num_agents, seed, python=sys.executable):
    """The run's command line; call it once starts_from() is not ""."""
    script, flags = VARIANTS[variant]
    if num_agents != 3:  # zero-shot columns come from the runs trained on 3 UAVs
        flags = [f for f in flags if f not in ZERO_SHOT]
    checkpoint = starts_from(args, variant, num_agents, seed)
    if checkpoint:
        flags = [*flags, "--init-from", checkpoint, *CURRICULUM]
    elif num_agents != 3:
        # 3 / N of the episodes: a step of N UAVs costs N / 3 times one of 3 or more, so a run is
        # not much longer
        episodes = script_defaults(script, "total_episodes")["total_episodes"] * 3 // num_agents
        flags = [*flags, "--total-episodes", str(episodes)]
    return [
        python,
        f"{script}.py",
        *flags,
        "--num-agents",
        str(num_agents),
        "--seed",
        str(seed),
        "--exp-name",
        slug(variant),
        "--output-dir",
        run_folder(args, variant, num_agents, seed),
        *(QUICK if args.quick else []),
    ]


def finished(folder):
    """The run's folder (the script's own sub-folder) once its eval.json exists, else None."""
    done = sorted(glob.glob(os.path.join(folder, "*", "eval.json")))
    return os.path.dirname(done[-1]) if done else None


def records_path(args):
    return os.path.join(os.path.dirname(os.path.abspath(args.results)), "results", RECORDS)


def save_records(args, plan):
    """Add every finished run of the plan to the records beside the report (others are kept)."""
    path = records_path(args)
    records = {}
    if os.path.exists(path):
        with open(path) as f:
            records = json.load(f)
    for p in plan:
        folder = finished(run_folder(args, *p))
        if not folder:
            continue
        with open(os.path.join(folder, "eval.json")) as f, open(
            os.path.join(folder, "args.json")
        ) as g, open(os.path.join(folder, "progress.csv")) as h:
            evaluation, run_args, rows = json.load(f), json.load(g), list(csv.DictReader(h))
        kept = sorted({*range(0, len(rows), -(-len(rows) // 200)), len(rows) - 1})
        records[os.path.basename(run_folder(args, *p))] = {
            "finished_at": os.path.getmtime(os.path.join(folder, "eval.json")),
            "folder": os.path.basename(folder),
            "args": run_args,
            "eval": evaluation,
            "progress": [[rows[i][c] for c in RECORDED_COLUMNS] for i in kept],
        }
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:  # a run per line: a new run is a one-line diff
        lines = [f"{json.dumps(k)}: {json.dumps(v)}" for k, v in sorted(records.items())]
        f.write("{\n" + ",\n".join(lines) + "\n}\n")


def restore_records(args, plan):
    """Write a run folder (eval.json, args.json, the recorded progress rows; no model.pt) for each
    run of the plan that the records hold and this machine has not finished."""
    if not os.path.exists(records_path(args)):
        return
    with open(records_path(args)) as f:
        records = json.load(f)
    for p in plan:
        record = records.get(os.path.basename(run_folder(args, *p)))
        if record is None or finished(run_folder(args, *p)):
            continue
        folder = os.path.join(run_folder(args, *p), record["folder"])
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, "args.json"), "w") as f:
            json.dump(record["args"], f, indent=2)
        with open(os.path.join(folder, "progress.csv"), "w", newline="") as f:
            csv.writer(f).writerows([RECORDED_COLUMNS, *record["progress"]])
        with open(os.path.join(folder, "eval.json"), "w") as f:
            json.dump(record["eval"], f, indent=2)
        os.utime(os.path.join(folder, "eval.json"), (record["finished_at"],) * 2)


def running_elsewhere(folder):
    """True while the run in this folder is alive in another sweep: its marker names a live PID on
    this machine.

    A marker written on another machine counts as alive, since its PID cannot be checked from here.
    """
    try:
        with open(os.path.join(folder, RUNNING)) as f:
            host, pid = f.read().split()
        if host == platform.node():
            os.kill(int(pid), 0)  # signal 0 checks that the process exists and sends nothing
    except (OSError, ValueError):  # no marker, an unreadable one, or its process is gone
        return False
    return True


def run(args, variant, num_agents, seed):
    """The run's exit code, or None when it finished or started in another sweep since this one
    began."""
    folder = run_folder(args, variant, num_agents, seed)
    if finished(folder) or running_elsewhere(folder):
        return variant, num_agents, seed, None
    os.makedirs(folder, exist_ok=True)
    marker = os.path.join(folder, RUNNING)
    with open(os.path.join(folder, "log.txt"), "w") as log:
        process = subprocess.Popen(
            command(args, variant, num_agents, seed), cwd=ROOT, stdout=log, stderr=log
        )
        with open(marker, "w") as f:  # the child's PID: it outlives a sweep that was killed
            f.write(f"{platform.node()} {process.pid}\n")
        code = process.wait()
    os.remove(marker)
    return variant, num_agents, seed, code, os.path.join(folder, "log.txt")


def re_evaluate(args, variant, num_agents, seed):
    """Evaluate a finished run's model.pt again with the script as it is now (--eval-only), and put
    the new eval.json in the run's folder. The file keeps the training's time, which the report
    gives as when it finished.
    """
    log_path = os.path.join(run_folder(args, variant, num_agents, seed), "re-evaluate.log")
    folder = finished(run_folder(args, variant, num_agents, seed))  # main passes runs with a model
    evaluation = os.path.join(folder, "eval.json")
    with tempfile.TemporaryDirectory(dir=folder) as scratch, open(log_path, "w") as log:
        checkpoint = os.path.abspath(os.path.join(folder, "model.pt"))
        code = subprocess.call(
            [
                sys.executable,
                f"{VARIANTS[variant][0]}.py",
                "--eval-only",
                "--checkpoint",
                checkpoint,
                "--output-dir",
                scratch,
            ],
            cwd=ROOT,
            stdout=log,
            stderr=log,
        )
        if code == 0:
            trained_at = os.path.getmtime(evaluation)
            os.replace(glob.glob(os.path.join(scratch, "*", "eval.json"))[0], evaluation)
            os.utime(evaluation, (trained_at, trained_at))
    return variant, num_agents, seed, code, log_path


def in_parallel(args, job, plan, what):
    """job(args, *p) for each p of the plan, args.workers at a time; the failures, one line each."""
    failed = []
    with concurrent.futures.ThreadPoolExecutor(args.workers) as pool:
        jobs = [pool.submit(job, args, *p) for p in plan]
        for done in tqdm(
            concurrent.futures.as_completed(jobs), total=len(jobs), unit="run", desc=what
        ):
            variant, num_agents, seed, code, log = done.result()
            if code:
                failed.append(
                    f"{variant}, N = {num_agents}, seed {seed}: exit code {code}, log in {log}"
                )
    for line in failed:
        print(f"failed: {line}")
    return failed


def sweep(args, plan):
    """The runs not finished yet: those from scratch or from 3 UAVs' finished runs first, then
    those whose 3-UAV run this sweep made."""
    todo = [p for p in plan if finished(run_folder(args, *p)) is None]
    elsewhere = [p for p in todo if running_elsewhere(run_folder(args, *p))]
    todo = [p for p in todo if p not in elsewhere]
    workers = f"{args.workers} worker" + "s" * (args.workers > 1)
    running = f"{len(elsewhere)} running in another sweep, " if elsewhere else ""
    print(
        f"{len(plan)} runs: {len(plan) - len(todo) - len(elsewhere)} finished before, "
        f"{running}{len(todo)} to run "
        f"on {workers}"
    )
    for p in elsewhere:
        marker = os.path.join(run_folder(args, *p), RUNNING)
        print(f"left to the other sweep: {marker} (delete it if that sweep is gone)")
    later = [p for p in todo if starts_from(args, *p) == ""]
    failed = in_parallel(args, run, [p for p in todo if p not in later], "benchmark")
    if later:
        failed += in_parallel(
            args, run, [p for p in later if starts_from(args, *p)], "benchmark, from 3 UAVs"
        )
    for variant, num_agents, seed in (p for p in later if starts_from(args, *p) == ""):
        print(
            f"not run: {variant}, N = {num_agents}, seed {seed}: its 3-UAV run did not finish, or "
            "was restored from the records without its model.pt"
        )
    return failed


# ---------------------------------------------------------------------- the cost of an update round
COST_ROWS = {  # each script at its defaults, and the paper's Eq. (8) actor loss in the transformer
    "maddpg.py": ("maddpg", []),
    "rmaddpg.py": ("rmaddpg", []),
    "graph_maddpg.py": ("graph_maddpg", []),
    "graph_transformer_maddpg.py": ("graph_transformer_maddpg", []),
    "graph_transformer_maddpg.py --no-centralised-gradient": (
        "graph_transformer_maddpg",
        ["--no-centralised-gradient"],
    ),
}
COST_ROWS_OF_ACTING, COST_ROWS_OF_UPDATES = 24, 8
"""progress.csv rows (one per batch of episodes of all env copies) timed before and after learning
starts"""


def update_cost(
    script, flags, num_agents, folder, acting=COST_ROWS_OF_ACTING, updates=COST_ROWS_OF_UPDATES
):
    """(ms per update round, env-steps/s of acting alone) of a script, read off its own
    progress.csv.

    The script runs with its defaults, except that learning starts after `acting` + 1 batches of
    episodes: the rows before time acting alone, the `updates` rows after (past one that warms up)
    time acting plus a known number of rounds.
    """
    # the defaults that size a row: its env steps
    defaults = script_defaults(script, "num_envs", "max_steps", "update_every", "batch_size")
    steps_per_row = defaults["num_envs"] * defaults["max_steps"]
    acting_rows = max(acting + 1, -(-defaults["batch_size"] // steps_per_row))
    rows = acting_rows + 1 + updates  # the first row with updates only warms them up
    budget = (
        f"--num-agents {num_agents} --total-episodes {rows * defaults['num_envs']} "
        f"--learning-starts {acting_rows * steps_per_row} --eval-episodes 1 --eval-max-steps 2"
    )
    cmd = [sys.executable, f"{script}.py", *flags, *budget.split(), "--no-capture-gif"]
    cmd += ["--output-dir", folder]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    with open(glob.glob(os.path.join(folder, "*", "progress.csv"))[0]) as f:
        # seconds per row
        wall = np.diff([0.0] + [float(r["wall_time"]) for r in csv.DictReader(f)])
    acting = float(np.mean(wall[1:acting_rows]))  # row 0 pays torch's first calls
    with_updates = float(np.median(wall[acting_rows + 1 :]))  # a hiccup skews no mean
    rounds_per_row = steps_per_row / defaults["update_every"]
    return 1000 * (with_updates - acting) / rounds_per_row, steps_per_row / acting


def cost_table(args):
    """The update-round cost of every script at every --num-agents, one run at a time, as a markdown
    table."""
    lines = [
        "| script | "
        + " | ".join(f"N = {n}: ms per round, env-steps/s acting" for n in args.num_agents)
        + " |",
        "|---|" + "---|" * len(args.num_agents),
    ]
    with tempfile.TemporaryDirectory() as scratch:
        for name, (script, flags) in tqdm(COST_ROWS.items(), unit="script", desc="update cost"):
            cells = []
            for n in args.num_agents:
                ms, sps = update_cost(script, flags, n, os.path.join(scratch, f"{slug(name)}__{n}"))
                cells.append(f"{ms:.1f}, {sps:,.0f}")
            lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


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
            with open(os.path.join(folder, "eval.json")) as f, open(
                os.path.join(folder, "progress.csv")
            ) as g:
                runs.append((json.load(f), list(csv.DictReader(g))[-1]))
    return runs


def evaluations_at(args, variant, num_agents, seeds):
    """Evaluations at N: of the runs trained at scale (a graph row's curriculum on 6 UAVs is also
    evaluated on 9), and zero-shot of the runs trained on 3 (the graph rows)."""

    def at(trained_on):
        return [
            e if trained_on == num_agents else e["by_num_agents"][str(num_agents)]
            for e, _ in load_runs(args, variant, trained_on, seeds)
            if trained_on == num_agents or str(num_agents) in e.get("by_num_agents", {})
        ]

    return at(CURRICULUM_NUM_AGENTS if curriculum(variant) else num_agents), at(3)


def trained_label(variant):
    """How a row's runs at scale were trained, as the table and the claims name it."""
    return f" (3 → {CURRICULUM_NUM_AGENTS} UAVs)" if curriculum(variant) else ""


def steps_cell(evaluations, score=False):
    """Mean ± std over seeds of the steps to reach the goal, with the success fraction (and the
    normalised score and the fraction of targets covered at the last step, where recorded)."""
    if not evaluations:
        return "-"
    steps = mean_std([e["steps_to_goal_mean"] for e in evaluations], 1)
    cell = f"{steps} ({np.mean([e['success_rate'] for e in evaluations]):.2f})"
    if not score:
        return cell
    cell += f", score {mean_std([e['normalized_score'] for e in evaluations], 2)}"
    covered = [e.get("coverage_at_end") for e in evaluations]
    return cell if None in covered else cell + f", covered {mean_std(covered, 2)}"


def end_cell(evaluations):
    """Where the UAVs are at the last evaluation step: each target's distance to its nearest UAV,
    and UAV speed (a policy that circles its targets shows a gap above the goal radius, 0.1, at a
    speed well above 0).
    """
    gaps, speeds = (
        [e.get(key) for e in evaluations] for key in ("target_gap_at_end", "speed_at_end")
    )
    return "-" if not gaps or None in gaps else f"{mean_std(gaps, 3)}, {mean_std(speeds, 3)}"


def table(args, variants, seeds):
    head = (
        "| row | return per agent 1 / 2 / 3 (N = 3) | steps to goal (success), N = 3 | "
        "N = 6: steps, score, targets covered | N = 9: the same | score (N = 3) | "
        "at the end, N = 3: target gap, speed | decision ms | training s | "
        "env-steps/s |"
    )
    lines = [head, "|" + "---|" * 10]
    for variant in variants:
        at_three = load_runs(args, variant, 3, seeds)
        evaluations = [e for e, _ in at_three]
        returns = (
            " / ".join(
                mean_std([e["return_per_agent"][i] for e in evaluations], 1) for i in range(3)
            )
            if evaluations
            else "-"
        )
        cells = [variant, returns, steps_cell(evaluations)]
        for n in (6, 9):
            trained, zero_shot = evaluations_at(args, variant, n, seeds)
            parts = [steps_cell(trained, score=True) + trained_label(variant)] if trained else []
            parts += [steps_cell(zero_shot, score=True) + " zero-shot"] if zero_shot else []
            cells.append("; ".join(parts) or "-")
        cells += [
            mean_std([e["normalized_score"] for e in evaluations], 3),
            end_cell(evaluations),
            mean_std([e["decision_ms"] for e in evaluations], 3),
            mean_std([float(row["wall_time"]) for _, row in at_three], 0),
            mean_std([float(row["sps"]) for _, row in at_three], 0),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    episodes, max_steps = evaluation_budget(args)
    for name in ("oracle", "random"):
        base = {
            n: env_wargame.baselines(n, episodes=episodes, max_steps=max_steps)[name]
            for n in (3, 6, 9)
        }
        returns = " / ".join(f"{r:.1f}" for r in base[3]["return_per_agent"])
        steps = [steps_cell([base[n]]) for n in (3, 6, 9)]
        score = 1.0 if name == "oracle" else 0.0  # the two ends of the normalised scale
        lines.append(
            f"| {name} | {returns} | {' | '.join(steps)} | {score:.3f} | {end_cell([base[3]])} "
            "| - | - | - |"
        )
    return "\n".join(lines)


def short_table(args, variants, seeds):
    """Table 1 in short, the means over seeds of its main cells: the table the README copies."""

    def mean(evaluations, key, digits):
        return f"{np.mean([e[key] for e in evaluations]):.{digits}f}" if evaluations else "-"

    def at_scale(evaluations):  # trained on more, zero-shot
        return " / ".join(
            f"{mean(e, 'normalized_score', 2)} ({mean(e, 'success_rate', 2)})" if e else "-"
            for e in evaluations
        )

    lines = [
        "| row | seeds | score, N = 3 | success | steps to goal "
        "| N = 6: score (success), trained on more / zero-shot | N = 9: the same | training s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for variant in variants:
        runs = load_runs(args, variant, 3, seeds)
        evaluations = [e for e, _ in runs]
        steps = [e["steps_to_goal_mean"] for e in evaluations if e["steps_to_goal_mean"]]
        cells = [
            variant,
            str(len(runs)),
            mean(evaluations, "normalized_score", 3),
            mean(evaluations, "success_rate", 2),
            f"{np.mean(steps):.1f}" if steps else "-",
            *(at_scale(evaluations_at(args, variant, n, seeds)) for n in (6, 9)),
            f"{np.mean([float(row['wall_time']) for _, row in runs]):,.0f}" if runs else "-",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    episodes, max_steps = evaluation_budget(args)
    oracle = [
        env_wargame.baselines(n, episodes=episodes, max_steps=max_steps)["oracle"]
        for n in (3, 6, 9)
    ]
    steps, success = f"{oracle[0]['steps_to_goal_mean']:.1f}", f"{oracle[0]['success_rate']:.2f}"
    scale = [f"1.00 ({b['success_rate']:.2f})" for b in oracle[1:]]  # its score is 1 by definition
    lines.append(f"| oracle | - | 1.000 | {success} | {steps} | {scale[0]} | {scale[1]} | - |")
    return "\n".join(lines)


# ---------------------------------------------------------------------- the paper's claims
# (claim of the paper's Table 1, metric, the row it says does better, the rows it says do worse,
# what those rows differ in: one thing where a controlled pair exists, else every difference)
EVERY_ROW = ["MADDPG", "RMADDPG", "Graph", "GT on critic", "GT on actor"]
CLAIMS = [
    (
        "GT on critic and actor earns the most reward per agent",
        "reward",
        "GT on critic and actor",
        EVERY_ROW,
        "everything: scripts, widths, batch sizes, rates and budgets",
    ),
    (
        "RMADDPG earns more than MADDPG",
        "reward",
        "RMADDPG",
        ["MADDPG"],
        "a GRU in every network",
    ),
    (
        "MADDPG earns more than the graph convolution alone",
        "reward",
        "MADDPG",
        ["Graph"],
        "per-agent layers against shared graph filters",
    ),
    (
        "Attention earns more than graph convolution",
        "reward",
        "GT on critic and actor",
        ["GT script, graph filters"],
        "attention against graph filters in both networks",
    ),
    (
        "The RNN earns more than no RNN, in the graph transformer",
        "reward",
        "GT on critic and actor",
        ["GT script, no RNN"],
        "GRU states carried through the episode against zeroed ones",
    ),
    (
        "GT on critic and actor earns more than on either alone",
        "reward",
        "GT on critic and actor",
        ["GT on actor", "GT on critic"],
        "attention in the other network too",
    ),
    (
        "GT on actor earns more than GT on critic",
        "reward",
        "GT on actor",
        ["GT on critic"],
        "which network has the attention",
    ),
    (
        "GT on critic and actor reaches the goal in the fewest steps, N = 3",
        "steps at 3",
        "GT on critic and actor",
        EVERY_ROW,
        "everything, as in the first claim",
    ),
    (
        "GT on critic and actor reaches the goal in fewer steps than MADDPG and RMADDPG, N = 6",
        "steps at 6",
        "GT on critic and actor",
        ["MADDPG", "RMADDPG"],
        "everything, and the training at scale: the curriculum against from scratch",
    ),
    (
        "GT on critic and actor reaches the goal in fewer steps than MADDPG and RMADDPG, N = 9",
        "steps at 9",
        "GT on critic and actor",
        ["MADDPG", "RMADDPG"],
        "as at N = 6",
    ),
    (
        "MADDPG takes the least time per decision",
        "decision ms",
        "MADDPG",
        ["RMADDPG", "Graph", "GT on critic", "GT on actor", "GT on critic and actor"],
        "the networks",
    ),
]
METRICS = {  # what a claim compares: its label in the report, and whether higher is better
    "reward": ("return per agent", True),
    "steps at 3": ("steps to goal, a failed episode counted as the horizon", False),
    "steps at 6": ("steps to goal at N = 6, a failed episode counted as the horizon", False),
    "steps at 9": ("steps to goal at N = 9, a failed episode counted as the horizon", False),
    "decision ms": ("decision ms", False),
}


def metric_values(args, variant, seeds, metric):
    """One value per finished seed, and " (zero-shot)" where N = 6 or 9 comes from the networks
    trained on 3."""
    horizon = evaluation_budget(args)[1]

    def steps(e):  # a failed episode counts as the whole horizon, as the paper's "1000+"
        return (
            e["success_rate"] * (e["steps_to_goal_mean"] or 0.0) + (1 - e["success_rate"]) * horizon
        )

    if metric in ("steps at 6", "steps at 9"):
        trained, zero_shot = evaluations_at(args, variant, int(metric[-1]), seeds)
        return (
            ([steps(e) for e in trained], trained_label(variant))
            if trained
            else ([steps(e) for e in zero_shot], " (zero-shot)")
        )
    values = {
        "reward": lambda e: float(np.mean(e["return_per_agent"])),
        "steps at 3": steps,
        "decision ms": lambda e: e["decision_ms"],
    }[metric]
    return [values(e) for e, _ in load_runs(args, variant, 3, seeds)], ""


def verdict(better, others, higher_is_better):
    """Whether the values (one per seed) of the row said to be better beat every other row's, on the
    means, and whether each gap is wider than the sum of the two std (else "within the seeds'
    spread")."""
    sign = 1 if higher_is_better else -1
    gaps = [(sign * (np.mean(better) - np.mean(o)), np.std(better) + np.std(o)) for o in others]
    holds = all(gap > 0 for gap, _ in gaps)
    if min(len(better), *map(len, others)) < 2:
        # no spread to weigh the gap against
        return ("holds" if holds else "does not hold") + ", on one seed"
    clear = (
        all(gap > width for gap, width in gaps)
        if holds
        else any(-gap > width for gap, width in gaps)
    )
    return ("holds" if holds else "does not hold") + ("" if clear else ", within the seeds' spread")


def check_claims(args, seeds):
    """Each claim of CLAIMS against the finished runs: a markdown table of the evidence and its
    verdict."""
    lines = [
        "| the paper's claim | the rows differ in | here: mean ± std over seeds | verdict |",
        "|---|---|---|---|",
    ]
    horizon = evaluation_budget(args)[1]
    for claim, metric, better, worse, difference in CLAIMS:
        measured = {row: metric_values(args, row, seeds, metric) for row in [better, *worse]}
        measured = {row: (values, note) for row, (values, note) in measured.items() if values}
        label, higher_is_better = METRICS[metric]
        evidence = f"{label}: " + "; ".join(
            f"{row} {mean_std(values, 3 if metric == 'decision ms' else 1)}{note}"
            for row, (values, note) in measured.items()
        )
        if better not in measured or len(measured) < 2:
            result = "not measured"
        elif metric.startswith("steps") and all(
            v == horizon for values, _ in measured.values() for v in values
        ):
            # a tie at the horizon says nothing
            result = "not decided: no episode of any row reached the goal"
        else:
            others = [values for row, (values, _) in measured.items() if row != better]
            result = verdict(measured[better][0], others, higher_is_better)
        if len(worse) <= 2 and metric not in ("steps at 6", "steps at 9"):
            # a pair of rows (or two) on 3 UAVs: the Args they train with apart, off the scripts
            difference += "; Args: " + "; ".join(
                (f"against {row}, " if len(worse) > 1 else "") + args_apart(better, row)
                for row in worse
            )
        lines.append(f"| {claim} | {difference} | {evidence if measured else '-'} | {result} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------- RESULTS.md
def machine():
    """The CPU, its cores and the versions that made the numbers."""
    cpu = platform.processor() or platform.machine()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            cpu = next(
                (line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu
            )
    versions = ", ".join(
        f"{p} {importlib.metadata.version(p)}" for p in ("torch", "numpy", "pymunk")
    )
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {versions}"


def write_results(args, plan, text, argv):
    """The report: how it was made, this world's Table 1, the paper's, its claims checked, the
    curves."""
    folder = os.path.join(os.path.dirname(os.path.abspath(args.results)), "results")
    os.makedirs(folder, exist_ok=True)
    plots = [name for name in FIGURES if os.path.exists(os.path.join(args.output_dir, name))]
    for name in plots:
        shutil.copy(os.path.join(args.output_dir, name), os.path.join(folder, name))
    done = [finished(run_folder(args, *p)) for p in plan]
    times = sorted(os.path.getmtime(os.path.join(d, "eval.json")) for d in done if d)
    when = [
        datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")
        for t in times
    ]
    episodes, horizon = evaluation_budget(args)
    paper = "\n".join(
        f"| {row} | {reward} | {steps} | {ms} |"
        for row, (reward, steps, ms) in PAPER_TABLE_1.items()
    )
    kept = "## Reading\n\nNot written yet for this sweep.\n"
    scale_seeds = args.seeds[: args.seeds_at_scale]
    scale_note = (
        f" The runs trained on more than 3 UAVs are of seed {', '.join(map(str, scale_seeds))} "
        "only (`--seeds-at-scale`)."
        if scale_seeds != args.seeds and set(args.num_agents) != {3}
        else ""
    )
    if os.path.exists(args.results):
        with open(args.results) as f:
            kept = f.read().partition(READING_MARK + "\n")[2] or kept
    report = f"""# Results: the paper's Table 1 and Figures 4-5 on this world

Written by `python benchmark.py {shlex.join(argv)}` from {len(times)} of {len(plan)} planned runs
{f"(finished between {when[0]} and {when[-1]} UTC)" if when else ""} on {machine()}, one thread
each.

Every number is from the scripts' own noise-free evaluation: {episodes} fixed episodes of {horizon}
steps on `EVAL_SEED`, never a training seed. Cells are mean ± std over seeds (population std). The
reward is shared, so the three "return per agent" figures are the same team return. Steps to goal
are over the episodes that covered every target, followed by the fraction of episodes that did. At
N = 6 and 9, MADDPG and RMADDPG trained on N from scratch; a graph row's "3 → 6 UAVs" is its
network trained on 3 UAVs, then on 6 ({' '.join(CURRICULUM[:4])}), and "zero-shot" its network
trained on 3 run as it is. The score is `(R - R_random) / (R_oracle - R_random)` against the
baselines at that N.{scale_note}

## Table 1 on this world

{text}

In short (means over seeds; the README's table):

{short_table(args, args.variants, args.seeds)}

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
    with open(args.results, "w") as f:
        f.write(report)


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
                curves.append(
                    (
                        np.array([float(r["episode"]) for r in rows]),
                        np.array([float(r["team_return"]) for r in rows]),
                    )
                )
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


def sbatch_script(args, plan, argv):
    """A Slurm array job with one task per run of the plan, each the command --print-commands
    prints; --report-only then builds the table and the report from their folders."""
    cases = [
        f"  {i}) {shlex.join(command(args, *p, python='python'))} ;;" for i, p in enumerate(plan)
    ]
    report = shlex.join(["python", "benchmark.py", *[a for a in argv if a != "--print-sbatch"]])
    lines = [
        "#!/bin/bash",
        "#SBATCH --job-name=graph-maddpg-benchmark",
        f"#SBATCH --array=0-{len(plan) - 1}",
        "#SBATCH --cpus-per-task=1",
        "#SBATCH --time=04:00:00",
        f"# written by: python benchmark.py {shlex.join(argv)}",
        "# Submit it from the repository with `sbatch FILE`; when every task is done, collect:",
        f"#   {report} --report-only",
        'cd "${SLURM_SUBMIT_DIR:-.}"',
        'case "$SLURM_ARRAY_TASK_ID" in',
        *cases,
        '  *) echo "no run number $SLURM_ARRAY_TASK_ID in this array" >&2; exit 2 ;;',
        "esac",
    ]
    return "\n".join(lines)


def positive(text):
    """An argparse type: a count of one or more."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return int(text)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--variants",
        nargs="+",
        default=list(VARIANTS),
        choices=list(VARIANTS),
        metavar="ROW",
        help=f"rows of Table 1 to run, of: {', '.join(VARIANTS)}",
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument(
        "--num-agents",
        nargs="+",
        type=positive,
        default=[3],
        help="UAV counts to train on (a graph row at scale: the curriculum on 6, evaluated on 9)",
    )
    parser.add_argument(
        "--seeds-at-scale",
        type=positive,
        metavar="K",
        help="train only the first K seeds on UAV counts other than 3 (default: every seed)",
    )
    parser.add_argument(
        "--workers", type=positive, default=os.cpu_count(), help="runs side by side (one core each)"
    )
    parser.add_argument(
        "--output-dir", default="benchmark", help="runs, plots and the table go here"
    )
    parser.add_argument(
        "--quick", action="store_true", help="a tiny budget per run: the pipeline, not results"
    )
    parser.add_argument(
        "--print-commands",
        action="store_true",
        help="print one command line per run not finished yet and stop",
    )
    parser.add_argument(
        "--print-sbatch",
        action="store_true",
        help="print a Slurm array job, one task per run not finished yet, and stop",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: curves, table and report from the runs finished so far (or elsewhere)",
    )
    parser.add_argument(
        "--re-evaluate",
        action="store_true",
        help="train nothing: evaluate each finished run's model.pt again with the scripts as they "
        "are now (new eval.json fields), then curves, table and report",
    )
    parser.add_argument(
        "--update-cost",
        action="store_true",
        help="train nothing: time one update round and acting alone for each script at each "
        "--num-agents, one after the other, and print the table",
    )
    parser.add_argument(
        "--results", metavar="PATH", help="also write the report (RESULTS.md), its plots beside it"
    )
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    # 3 UAVs first, then seed by seed, so that a sweep stopped half way has every row at its first
    # seeds
    plan = [(v, n, s) for n in args.num_agents if n == 3 for s in args.seeds for v in args.variants]
    seeds_at_scale = args.seeds[: args.seeds_at_scale]  # every seed when the flag is not given
    plan += [
        (v, n, s)
        for s in seeds_at_scale
        for v in args.variants
        for n in counts_at_scale(v, args.num_agents)
    ]
    if args.update_cost:
        print(cost_table(args))
        return 0
    if args.results:  # recorded runs count as finished, here as on the machine that ran them
        restore_records(args, plan)
    if args.print_sbatch or args.print_commands:
        done = [p for p in plan if finished(run_folder(args, *p))]
        waiting = [p for p in plan if p not in done and starts_from(args, *p) == ""]
        if done:  # on stderr: the printed lines stay commands
            print(f"{len(done)} runs finished before: not printed", file=sys.stderr)
        if waiting:
            print(
                f"{len(waiting)} runs start from 3-UAV runs that have not finished: print the "
                "commands again once they have",
                file=sys.stderr,
            )
        ready = [p for p in plan if p not in done and p not in waiting]
        if ready and args.print_sbatch:
            print(sbatch_script(args, ready, argv))
        elif ready:
            print("\n".join(shlex.join(command(args, *p, python="python")) for p in ready))
        return 0
    if args.report_only:
        failed = []
    elif args.re_evaluate:
        failed = in_parallel(
            args, re_evaluate, [p for p in plan if model_of(run_folder(args, *p))], "re-evaluate"
        )
    else:
        failed = sweep(args, plan)
    for name, variants in FIGURES.items():
        plot_curves(
            args,
            args.seeds,
            os.path.join(args.output_dir, name),
            [v for v in variants if v in args.variants],
        )
    text = table(args, args.variants, args.seeds)
    with open(os.path.join(args.output_dir, "table.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    print(f"table and curves written to {args.output_dir}")
    if args.results:
        write_results(args, plan, text, argv)
        save_records(args, plan)
        print(f"report written to {args.results}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

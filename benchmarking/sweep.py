"""Running the plan: the runs not finished yet, a few at a time, each a script in a subprocess of
its own; resuming (a finished run is skipped, a run alive in another sweep is left to it, and the
records in results/runs.json stand in for run folders on a fresh clone); the cluster hand-off
(--print-commands, --print-sbatch); and --re-evaluate."""

import concurrent.futures
import csv
import glob
import json
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
from tqdm import tqdm

from benchmarking import fail
from benchmarking.rows import (VARIANTS, command, curriculum, finished, plan_flags, run_folder,
                               run_name, script_path, starts_from, training_args)
from training_run import (RUN_FIELDS, WORLD_BEFORE_ITS_OPTIONS, strict_json, write_atomically,
                          write_json, write_text)

RUNNING = "running.pid"
"""a run's marker while its process lives: `host pid`, so that a second sweep leaves it alone"""
RECORDS = "runs.json"
"""beside RESULTS.md's plots: what the report reads of each finished run. Run folders are not
committed, so a sweep on a fresh clone restores its finished runs from here and resumes"""
RECORD_FIELDS = {"finished_at", "folder", "args", "eval", "progress"}
RECORDED_COLUMNS = ("episode", "team_return", "wall_time", "sps")
"""the progress.csv columns that the curves and the table read"""
RECORDED_ROWS = 200
"""the most rows of a run's curve the records keep (binned)"""
RESTORED_FILES = {"args.json", "progress.csv", "eval.json"}
"""what restore_records writes of a run: no model.pt"""


def read_json(path):
    with open(path) as f:
        return json.load(f)


# ---------------------------------------------------------------------- the records
def records_path(args):
    return os.path.join(os.path.dirname(os.path.abspath(args.results)), "results", RECORDS)


def load_records(path, report=True):
    """The records file, {run name: record}. A line that does not parse (the file holds a run per
    line) or a record that is not one is reported on stderr and left out, so that its run counts
    as not recorded and runs again. A file that holds no records at all (not text, or JSON of
    another shape) stops the sweep with one sentence before it is overwritten."""
    if not os.path.exists(path):
        return {}
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as error:
        fail(f"{path} cannot be read as the records ({error.__class__.__name__}): move it away "
             "to start new ones")

    def say(where, what):
        if report:
            print(f"{where}: {what}: its run counts as not recorded and runs again",
                  file=sys.stderr)

    try:
        parts = [(path, json.loads(text))]  # the file whole, as save_records writes it
        if not isinstance(parts[0][1], dict):
            fail(f"{path} holds a JSON {type(parts[0][1]).__name__}, not records by run name: "
                 "move it away to start new ones")
    except json.JSONDecodeError:  # a run per line: keep the lines that parse, name the others
        parts = []
        for number, line in enumerate(text.splitlines(), 1):
            if line.strip() in ("{", "}", ""):
                continue
            try:
                parts.append((f"{path}, line {number}",
                              json.loads("{" + line.strip().rstrip(",") + "}")))
            except json.JSONDecodeError as error:
                say(f"{path}, line {number}", f"not a record ({error.msg})")
    records = {}
    for where, part in parts:
        for name, record in (part.items() if isinstance(part, dict) else []):
            problem = record_problem(record)
            if problem:
                say(where, f"the record of {name} {problem}")
            else:
                records[name] = record
    return records


def record_problem(record):
    """What makes a record unusable, or None: each field of the type restore_records writes, and
    a folder that is a plain name inside the run's folder."""
    if not isinstance(record, dict) or not RECORD_FIELDS <= record.keys():
        return f"lacks a field of {', '.join(sorted(RECORD_FIELDS))}"
    when, folder, progress = record["finished_at"], record["folder"], record["progress"]
    if type(when) not in (int, float) or not math.isfinite(when):
        return f"has a finished_at that is not a time ({when!r})"
    if not (isinstance(folder, str) and re.fullmatch(r"[\w.-]+", folder) and folder.strip(".")):
        return f"names a folder that is not a plain name inside the run's ({folder!r})"
    if not (isinstance(record["args"], dict) and isinstance(record["eval"], dict)):
        return "has args or eval that are not objects"
    if not (isinstance(progress, list)
            and all(isinstance(r, list) and len(r) == len(RECORDED_COLUMNS) for r in progress)):
        return f"has progress rows that are not lists of {len(RECORDED_COLUMNS)} values"
    return None


def binned(rows, bins=RECORDED_ROWS):
    """progress.csv rows in at most `bins` rows, each one stretch of the run: its mean team return,
    at its last row's episode and wall time. It is what the records keep of a run's curve and what
    flattens_by and the plots read of any curve, so that the report reads the same off a run here
    and off its record elsewhere (a curve of at most `bins` rows is its own)."""
    if len(rows) <= bins:
        return rows
    return [{**rows[part[-1]],
             "team_return": f"{np.mean([float(rows[i]['team_return']) for i in part]):.4f}"}
            for part in np.array_split(np.arange(len(rows)), bins)]


def save_records(args, plan):
    """Add every finished run of the plan to the records beside the report (others are kept)."""
    path = records_path(args)
    records = load_records(path, report=False)  # restore_records said what it left out
    for p in plan:
        folder = finished(run_folder(args, *p))
        if not folder:
            continue
        with open(os.path.join(folder, "progress.csv")) as f:
            rows = binned(list(csv.DictReader(f)))
        records[run_name(*p)] = {
            "finished_at": os.path.getmtime(os.path.join(folder, "eval.json")),
            "folder": os.path.basename(folder),
            "args": read_json(os.path.join(folder, "args.json")),
            "eval": read_json(os.path.join(folder, "eval.json")),
            "progress": [[row[c] for c in RECORDED_COLUMNS] for row in rows]}
    os.makedirs(os.path.dirname(path), exist_ok=True)
    lines = [f"{json.dumps(k)}: {strict_json(v)}"  # a run per line: a new run is a one-line diff
             for k, v in sorted(records.items())]
    write_text(path, "{\n" + ",\n".join(lines) + "\n}\n")


def restore_records(args, plan):
    """Write a run folder (eval.json, args.json, the recorded progress rows; no model.pt) for each
    run of the plan that the records hold and this machine has not finished."""
    records = load_records(records_path(args))
    for p in plan:
        name = run_name(*p)
        record = records.get(name)
        if record is None or finished(run_folder(args, *p)) or running_elsewhere(
                run_folder(args, *p)):  # the run that will finish there is the one to report
            continue
        apart = trained_apart(args, record["args"], *p)
        if apart:
            print(f"{records_path(args)}: {name} trained with other arguments than its row's "
                  f"today ({', '.join(apart)}): its run runs again", file=sys.stderr)
            continue
        folder = os.path.join(run_folder(args, *p), record["folder"])
        os.makedirs(folder, exist_ok=True)
        write_json(os.path.join(folder, "args.json"), record["args"])
        def write_progress(tmp):
            with open(tmp, "w", newline="") as f:
                csv.writer(f).writerows([RECORDED_COLUMNS, *record["progress"]])

        write_atomically(os.path.join(folder, "progress.csv"), write_progress)
        write_json(os.path.join(folder, "eval.json"), record["eval"])
        os.utime(os.path.join(folder, "eval.json"), (record["finished_at"],) * 2)


def train_restored_parents_again(args, plan):
    """A run at scale starts from its 3-UAV run's model.pt, which the records do not hold: on a
    fresh clone, each 3-UAV run of the plan that a run at scale not finished yet starts from, and
    that is only a restoration (the files restore_records writes, no model.pt), is removed, said
    in one sentence, and trains again before its run at scale. Nothing is lost: the restoration
    was written from its record."""
    for variant, num_agents, seed in plan:
        parent = (variant, 3, seed)
        if (parent not in plan or starts_from(args, variant, num_agents, seed) != ""
                or finished(run_folder(args, variant, num_agents, seed))):
            continue  # from scratch, from a model.pt here, or finished
        folder = finished(run_folder(args, *parent))
        if folder and set(os.listdir(folder)) <= RESTORED_FILES and not os.path.exists(
                os.path.join(run_folder(args, *parent), "log.txt")):  # the sweep's log of a run
            shutil.rmtree(run_folder(args, *parent))
            print(f"{run_name(*parent)} was restored from the records without its model.pt, "
                  f"which {run_name(variant, num_agents, seed)} starts from: it trains again",
                  file=sys.stderr)


def trained_apart(args, recorded, variant, num_agents, seed):
    """The Args a recorded run trained with that its run of the plan would not train with today, as
    `name then against now`: a record made before a default changed, or on another world (a record
    older than a world option: the world before it), runs again; so does a run at scale that
    started from another 3-UAV run than its seed's finished one. Only what says which run it is
    (its seed, N, where it writes) and how it ran (threads, device, GIF) is not compared."""
    recorded = WORLD_BEFORE_ITS_OPTIONS | recorded
    today = training_args(variant, tuple(plan_flags(args, variant, num_agents)))
    own = {*RUN_FIELDS, "seed", "num_agents", "threads", "cuda", "capture_gif"}
    apart = [f"{k} {recorded[k]} against {v}" if k in recorded else f"no {k} against {v}"
             for k, v in today.items() if k not in own and recorded.get(k) != v]
    if num_agents != 3 and curriculum(variant):
        parent = finished(run_folder(args, variant, 3, seed))  # trained here, or restored
        started = os.path.basename(os.path.dirname(recorded.get("init_from") or ""))
        if parent is None or started != os.path.basename(parent):
            apart.append(f"init_from {recorded.get('init_from') or 'none'} against "
                         f"{os.path.join(parent, 'model.pt') if parent else 'its 3-UAV run'}")
    return apart


def set_aside_stale(args, plan):
    """Move each finished run of the plan on this machine that trained with other Args than its
    row's today (trained_apart) to <run folder>.stale-<time>, said in one sentence: its run then
    runs again, and nothing reads it as today's, while the old run stays on disk."""
    for p in plan:
        folder = finished(run_folder(args, *p))
        apart = folder and trained_apart(args, read_json(os.path.join(folder, "args.json")), *p)
        if apart:
            aside = f"{run_folder(args, *p)}.stale-{time.strftime('%Y%m%d-%H%M%S')}"
            os.replace(run_folder(args, *p), aside)
            print(f"{folder} trained with other arguments than its row's today "
                  f"({', '.join(apart)}): moved to {aside}, its run runs again", file=sys.stderr)


# ---------------------------------------------------------------------- running
def running_elsewhere(folder):
    """True while the run in this folder is alive in another sweep: its marker names a live PID on
    this machine. A marker written on another machine counts as alive, since its PID cannot be
    checked from here."""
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
        return variant, num_agents, seed, None, None
    os.makedirs(folder, exist_ok=True)
    marker = os.path.join(folder, RUNNING)
    with open(os.path.join(folder, "log.txt"), "w") as log:
        process = subprocess.Popen(command(args, variant, num_agents, seed), stdout=log,
                                   stderr=log)
        with open(marker, "w") as f:  # the child's PID: it outlives a sweep that was killed
            f.write(f"{platform.node()} {process.pid}\n")
        code = process.wait()
    os.remove(marker)
    return variant, num_agents, seed, code, os.path.join(folder, "log.txt")


def re_evaluate(args, variant, num_agents, seed):
    """Evaluate a finished run's model.pt again with the script as it is now (--eval-only), and put
    the new eval.json in the run's folder. The file keeps the training's time, which the report
    gives as when it finished."""
    log_path = os.path.join(run_folder(args, variant, num_agents, seed), "re-evaluate.log")
    folder = finished(run_folder(args, variant, num_agents, seed))  # main passes runs with a model
    evaluation = os.path.join(folder, "eval.json")
    with tempfile.TemporaryDirectory(dir=folder) as scratch, open(log_path, "w") as log:
        checkpoint = os.path.abspath(os.path.join(folder, "model.pt"))
        code = subprocess.call([sys.executable, script_path(VARIANTS[variant][0]), "--eval-only",
                                "--checkpoint", checkpoint, "--output-dir", scratch],
                               stdout=log, stderr=log)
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
        for done in tqdm(concurrent.futures.as_completed(jobs), total=len(jobs), unit="run",
                         desc=what):
            variant, num_agents, seed, code, log = done.result()
            if code:
                failed.append(f"{variant}, N = {num_agents}, seed {seed}: exit code {code}, "
                              f"log in {log}")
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
    print(f"{len(plan)} runs: {len(plan) - len(todo) - len(elsewhere)} finished before, "
          f"{running}{len(todo)} to run on {workers}")
    for p in elsewhere:
        marker = os.path.join(run_folder(args, *p), RUNNING)
        print(f"left to the other sweep: {marker} (delete it if that sweep is gone)")
    later = [p for p in todo if starts_from(args, *p) == ""]
    failed = in_parallel(args, run, [p for p in todo if p not in later], "benchmark")
    if later:
        failed += in_parallel(args, run, [p for p in later if starts_from(args, *p)],
                              "benchmark, from 3 UAVs")
    for variant, num_agents, seed in (p for p in later if starts_from(args, *p) == ""):
        print(f"not run: {variant}, N = {num_agents}, seed {seed}: its 3-UAV run did not finish, "
              "or was restored from the records without its model.pt")
    return failed


# ---------------------------------------------------------------------- the cluster hand-off
def print_commands(args, plan, argv):
    """The runs not finished yet, as command lines (--print-commands) or as a Slurm array job
    (--print-sbatch); what is left out is said on stderr, so that stdout stays runnable."""
    done = [p for p in plan if finished(run_folder(args, *p))]
    waiting = [p for p in plan if p not in done and starts_from(args, *p) == ""]
    if done:
        print(f"{len(done)} runs finished before: not printed", file=sys.stderr)
    if waiting:
        print(f"{len(waiting)} runs start from 3-UAV runs that have not finished: print the "
              "commands again once they have", file=sys.stderr)
    ready = [p for p in plan if p not in done and p not in waiting]
    if ready and args.print_sbatch:
        print(sbatch_script(args, ready, argv))
    elif ready:
        print("\n".join(shlex.join(command(args, *p, python="python")) for p in ready))


def sbatch_script(args, plan, argv):
    """A Slurm array job with one task per run of the plan, each the command --print-commands
    prints; --report-only then builds the table and the report from their folders."""
    cases = [f"  {i}) {shlex.join(command(args, *p, python='python'))} ;;"
             for i, p in enumerate(plan)]
    report = shlex.join(["python", "benchmark.py", *[a for a in argv if a != "--print-sbatch"]])
    return "\n".join([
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
        "esac"])

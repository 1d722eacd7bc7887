"""Running the plan: the runs not finished yet, a few at a time, each a script in a subprocess of
its own; resuming (a finished run is skipped, a run alive in another sweep is left to it, and the
records in results/runs.json stand in for run folders on a fresh clone); the cluster hand-off
(--print-commands, --print-sbatch); and --re-evaluate.

The sweep creates and never destroys: a run folder is named by what it trains with
(rows.run_folder), so a changed default makes a new folder instead of moving an old one; records are
restored only into folders that do not exist yet; the sweep's own files in a run folder (its log,
its running marker) are new files beside any earlier ones. Only --re-evaluate replaces a file it
did not write, the eval.json it is asked to refresh."""

import concurrent.futures
import csv
import datetime
import functools
import glob
import itertools
import json
import math
import os
import platform
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile

import numpy as np
import torch
from tqdm import tqdm

from benchmarking import fail
from benchmarking.rows import (ADDED_SINCE, NOT_TRAINING, TRAINED_NETWORKS, VARIANTS, command,
                               curriculum, finished, in_the_way, model_of, options_gone,
                               plan_flags, run_folder, run_name, script_path, starts_from,
                               training_args)
from training_run import (RUN_FIELDS, WORLD_BEFORE_ITS_OPTIONS, strict_json,
                          write_atomically, write_json, write_text)

RUNNING = "running.pid"
"""a run's marker while its process lives: `host pid`, so that a second sweep leaves it alone; a
marker a killed sweep left stays, and the next is running-2.pid beside it (new_file)"""
RECORDS = "runs.json"
"""beside RESULTS.md's plots: what the report reads of each finished run. Run folders are not
committed, so a sweep on a fresh clone restores its finished runs from here and resumes"""
QUICK_RECORDS = "runs-quick.json"
"""--quick's records, apart: a run of the tiny budget never replaces a full run's record"""
RECORD_FIELDS = {"finished_at", "folder", "args", "eval", "progress"}
RECORDED_COLUMNS = ("episode", "team_return", "wall_time", "sps")
"""the progress.csv columns that the curves and the table read"""
RECORDED_ROWS = 200
"""the most rows of a run's curve the records keep (binned)"""
LATEST_TIME = datetime.datetime(2100, 1, 1, tzinfo=datetime.timezone.utc).timestamp()
"""a record's finished_at is a time from 1970 to this one (a file's time and a date can be both)"""
stopped = []
"""the signals (Ctrl-C, SIGTERM) that came while runs were under way: no run starts after one"""


def read_json(path):
    with open(path) as f:
        return json.load(f)


# ---------------------------------------------------------------------- the records
def records_path(args):
    """The records beside --results (--quick's apart), in its results/ folder."""
    return os.path.join(os.path.dirname(os.path.abspath(args.results)), "results",
                        QUICK_RECORDS if args.quick else RECORDS)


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
    if type(when) not in (int, float) or not (math.isfinite(when) and 0 <= when < LATEST_TIME):
        return f"has a finished_at that is not a time from 1970 to 2100 ({when!r})"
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


def record_lines(path):
    """The records file's lines as they are, {run name: the record's JSON text}, and the lines
    that hold no record (kept too: save_records writes over no record it does not replace). A
    file in another layout than a run per line gives each record as strict_json writes it."""
    if not os.path.exists(path):
        return {}, []
    with open(path, encoding="utf-8") as f:  # load_records has read it as text
        text = f.read()
    named, others = {}, []
    for line in text.splitlines():
        part = line.strip().rstrip(",")
        if part in ("{", "}", ""):
            continue
        try:
            entry = json.loads("{" + part + "}")
        except json.JSONDecodeError:  # kept by the name it starts with, or as a line apart
            name = re.match(r'"([\w.-]+)": ', part)
            if name:
                named[name[1]] = part[name.end():]
            else:
                others.append(part)
            continue
        for name, record in entry.items():  # one, as save_records writes it
            head = f"{json.dumps(name)}: "
            named[name] = part[len(head):] if part.startswith(head) else strict_json(record)
    try:
        whole = json.loads(text)
    except json.JSONDecodeError:
        return named, others
    return ({k: strict_json(v) for k, v in whole.items()}, []) if others else (named, others)


def save_records(args, plan):
    """Add every finished run of the plan to the records beside the report. Every other record is
    kept as the file has it, byte for byte, a record that load_records left out too."""
    path = records_path(args)
    load_records(path, report=False)  # a file of no records stops here; restore said the rest
    kept, others = record_lines(path)
    records = {}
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
    written = kept | {k: strict_json(v) for k, v in records.items()}
    lines = [f"{json.dumps(k)}: {v}"  # a run per line: a new run is a one-line diff
             for k, v in sorted(written.items())] + others
    write_text(path, "{\n" + ",\n".join(lines) + "\n}\n")


def save_networks(args, plan):
    """results/networks/<run name>.pt beside the records, for the runs of TRAINED_NETWORKS in the
    plan whose model.pt is here: its actor and what --eval-only reads (variant, Args, counts), not
    the critics and optimizers, nor the Args that name paths, a small file to commit
    (`--eval-only --checkpoint` takes it)."""
    for p in (p for p in TRAINED_NETWORKS if p in plan):
        model = model_of(run_folder(args, *p))
        if not model:
            continue
        saved = torch.load(model, map_location="cpu", weights_only=True)
        slim = {key: saved[key] for key in ("variant", "trained_for", "actor")}
        # where the run wrote and what it started from are no Args of the file: no path in it
        slim["args"] = {k: v for k, v in saved["args"].items() if k not in RUN_FIELDS}
        networks = "networks-quick" if args.quick else "networks"  # --quick's apart, as its records
        path = os.path.join(os.path.dirname(records_path(args)), networks, f"{run_name(*p)}.pt")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        write_atomically(path, lambda tmp: torch.save(slim, tmp))


def restore_records(args, plan):
    """A run folder (eval.json, args.json, the recorded progress rows; no model.pt) for each run of
    the plan that the records hold, trained with its row's Args of today, and whose folder does not
    exist here: a folder that does (finished, interrupted, running, anyone's) is not written into.
    Each is made whole under a temporary name, then renamed into place."""
    records = load_records(records_path(args))
    for p in plan:
        name, folder = run_name(*p), run_folder(args, *p)
        record = records.get(name)
        if record is None or os.path.lexists(folder):
            continue
        apart = trained_apart(args, record["args"], *p)
        if apart:
            print(f"{records_path(args)}: {name} trained with other arguments than its row's "
                  f"today ({', '.join(apart)}): its run runs again", file=sys.stderr)
            continue
        os.makedirs(os.path.dirname(folder), exist_ok=True)
        scratch = tempfile.mkdtemp(prefix=f".{name}.restoring-", dir=os.path.dirname(folder))
        try:
            write_record(os.path.join(scratch, record["folder"]), record)
            os.chmod(scratch, 0o755)  # as a folder os.makedirs makes, not mkdtemp's 0o700
            os.rename(scratch, folder)
        finally:
            if os.path.isdir(scratch):
                shutil.rmtree(scratch)  # this call's own scratch folder


def write_record(run_dir, record):
    """A recorded run's files in a new folder run_dir."""
    os.makedirs(run_dir)
    write_json(os.path.join(run_dir, "args.json"), record["args"])

    def write_progress(tmp):
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows([RECORDED_COLUMNS, *record["progress"]])

    write_atomically(os.path.join(run_dir, "progress.csv"), write_progress)
    write_json(os.path.join(run_dir, "eval.json"), record["eval"])
    os.utime(os.path.join(run_dir, "eval.json"), (record["finished_at"],) * 2)


def trained_apart(args, recorded, variant, num_agents, seed):
    """The Args a recorded run trained with that its run of the plan would not train with today, as
    `name then against now`: a record made before a default changed, or on another world (a record
    older than a world option: the world before it), runs again; so does a run at scale that
    started from another 3-UAV run than its seed's finished one. Only what says which run it is
    (its seed, N, where it writes) and how it ran (threads, device, GIF) is not compared."""
    recorded = WORLD_BEFORE_ITS_OPTIONS | ADDED_SINCE | recorded
    today = training_args(variant, tuple(plan_flags(args, variant, num_agents)))
    apart = [f"{k} {recorded[k]} against {v}" if k in recorded else f"no {k} against {v}"
             for k, v in today.items() if k not in NOT_TRAINING and recorded.get(k) != v]
    apart += options_gone(recorded, today)
    if num_agents != 3 and curriculum(variant):
        parent = finished(run_folder(args, variant, 3, seed))  # trained here, or restored
        started = os.path.basename(os.path.dirname(recorded.get("init_from") or ""))
        if parent is None or started != os.path.basename(parent):
            apart.append(f"init_from {recorded.get('init_from') or 'none'} against "
                         f"{os.path.join(parent, 'model.pt') if parent else 'its 3-UAV run'}")
    return apart


# ---------------------------------------------------------------------- running
def running_elsewhere(folder):
    """True while the run in this folder is alive in another sweep: one of its markers names a
    live PID on this machine. A marker written on another machine counts as alive, since its PID
    cannot be checked from here."""
    return any(marker_alive(path) for path in glob.glob(os.path.join(folder, "running*.pid")))


def marker_alive(path):
    """Whether a marker file names a live process here, or any process on another machine."""
    try:
        with open(path) as f:
            host, pid = f.read().split()
        if not (pid.isdigit() and int(pid) > 0):  # 0 and -1 would name a group, or every process
            return False
        if host == platform.node():
            os.kill(int(pid), 0)  # signal 0 checks that the process exists and sends nothing
    except (OSError, ValueError, OverflowError):  # unreadable, not `host pid`, or the run is gone
        return False
    return True


def new_file(folder, name):
    """A file of this name in `folder` made and opened for writing, or NAME-2.EXT, NAME-3.EXT, ...
    beside it when that name is taken: the sweep writes over no file."""
    stem, extension = os.path.splitext(name)
    for attempt in itertools.count(1):
        path = os.path.join(folder, name if attempt == 1 else f"{stem}-{attempt}{extension}")
        try:
            return open(path, "x")
        except (FileExistsError, IsADirectoryError):
            continue


def still_to_run(args, plan):
    """(the runs of the plan this machine has to run, those of them that run again though they
    finished, the runs alive in another sweep). A finished 3-UAV run without its model.pt (restored
    from the records) runs again while a stage of the plan has still to start from it; its
    restored folder stays beside the new run."""
    elsewhere = [p for p in plan if running_elsewhere(run_folder(args, *p))]
    stages = [(v, n, s) for v, n, s in plan if n != 3 and curriculum(v)
              and (v, 3, s) in plan and (v, n, s) not in elsewhere
              and not finished(run_folder(args, v, n, s))]
    again = {(v, 3, s) for v, _, s in stages if not model_of(run_folder(args, v, 3, s))
             and finished(run_folder(args, v, 3, s))}
    todo = [p for p in plan if p not in elsewhere
            and (p in again or not finished(run_folder(args, *p)))]
    return todo, again - set(elsewhere), elsewhere


def run(args, variant, num_agents, seed, again=frozenset()):
    """The run's exit code, or None when it finished or started in another sweep since this one
    began, or a signal stopped the sweep before it started. A run in `again` runs though it has
    finished (a restored 3-UAV run that a stage starts from)."""
    folder = run_folder(args, variant, num_agents, seed)
    done = finished(folder) and (variant, num_agents, seed) not in again
    if stopped or done or running_elsewhere(folder):
        return variant, num_agents, seed, None, None
    os.makedirs(folder, exist_ok=True)
    with new_file(folder, "log.txt") as log:
        code, _ = supervised(folder, command(args, variant, num_agents, seed), log)
    if stopped:  # the run stopped with the sweep: no failure
        code = None
    return variant, num_agents, seed, code, log.name


def supervised(folder, argv, log, cwd=None):
    """Run argv to its end, output into log, with a running marker in folder while it lives (so
    that a second sweep or lab leaves the folder alone) and a signal to this process passed on
    (stop): (its exit code, its CPU seconds)."""
    with new_file(folder, RUNNING) as marker:
        process = subprocess.Popen(argv, cwd=cwd, stdout=log, stderr=subprocess.STDOUT)
        # the child's PID, not the sweep's: the child outlives a sweep that was killed
        marker.write(f"{platform.node()} {process.pid}\n")
        marker.flush()
        running[process.pid] = process
        if stopped:  # the signal came while it started
            process.send_signal(stopped[0])
        _, status, usage = os.wait4(process.pid, 0)
        process.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
        del running[process.pid]
    os.remove(marker.name)  # this run's own marker
    return process.returncode, usage.ru_utime + usage.ru_stime


running = {}
"""the runs this sweep started, by PID, while they run: a signal to the sweep is passed on"""


def stop(signum, frame):
    """Ctrl-C or SIGTERM: the runs under way are told too (each saves its model.pt and stops), no
    other run starts, and the sweep ends in one sentence."""
    stopped.append(signum)
    for process in list(running.values()):
        try:
            process.send_signal(signum)
        except OSError:  # it ended meanwhile
            pass


def re_evaluate(args, variant, num_agents, seed):
    """Evaluate a finished run's model.pt again with the script as it is now (--eval-only), and put
    the new eval.json in the run's folder. The file keeps the training's time, which the report
    gives as when it finished."""
    folder = finished(run_folder(args, variant, num_agents, seed))  # main passes runs with a model
    if stopped:
        return variant, num_agents, seed, None, None
    evaluation = os.path.join(folder, "eval.json")
    with (tempfile.TemporaryDirectory(dir=folder) as scratch,
          new_file(run_folder(args, variant, num_agents, seed), "re-evaluate.log") as log):
        checkpoint = os.path.abspath(os.path.join(folder, "model.pt"))
        code = subprocess.call([sys.executable, script_path(VARIANTS[variant][0]), "--eval-only",
                                "--checkpoint", checkpoint, "--output-dir", scratch],
                               stdout=log, stderr=log)
        if code == 0:
            trained_at = os.path.getmtime(evaluation)
            os.replace(glob.glob(os.path.join(scratch, "*", "eval.json"))[0], evaluation)
            os.utime(evaluation, (trained_at, trained_at))
    return variant, num_agents, seed, (None if stopped else code), log.name


def in_parallel(args, job, plan, what):
    """job(args, *p) for each p of the plan, args.workers at a time; the failures, one line each.
    Ctrl-C or SIGTERM stops it (stop)."""
    failed = []
    handlers = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with concurrent.futures.ThreadPoolExecutor(args.workers) as pool:
            jobs = [pool.submit(job, args, *p) for p in plan]
            for done in tqdm(concurrent.futures.as_completed(jobs), total=len(jobs), unit="run",
                             desc=what):
                variant, num_agents, seed, code, log = done.result()
                if code:
                    failed.append(f"{variant}, N = {num_agents}, seed {seed}: exit code {code}, "
                                  f"log in {log}")
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    for line in failed:
        print(f"failed: {line}")
    return failed


def sweep(args, plan):
    """The runs not finished yet: those from scratch or from 3 UAVs' finished runs first, then
    those whose 3-UAV run this sweep made."""
    todo, again, elsewhere = still_to_run(args, plan)
    workers = f"{args.workers} worker" + "s" * (args.workers > 1)
    running_there = f"{len(elsewhere)} running in another sweep, " if elsewhere else ""
    print(f"{len(plan)} runs: {len(plan) - len(todo) - len(elsewhere)} finished before, "
          f"{running_there}{len(todo)} to run on {workers}")
    for p in elsewhere:
        print(f"left to the other sweep: {run_folder(args, *p)} (delete its running*.pid if that "
              "sweep is gone)")
    blocked = [(p, in_the_way(run_folder(args, *p))) for p in todo]
    failed = [f"{v}, N = {n}, seed {s}: not run: {why}; move it away to run it"
              for (v, n, s), why in blocked if why]
    for line in failed:
        print(f"failed: {line}")
    todo = [p for p, why in blocked if not why]
    job = functools.partial(run, again=frozenset(again))
    later = [p for p in todo if starts_from(args, *p) == ""]
    failed += in_parallel(args, job, [p for p in todo if p not in later], "benchmark")
    if later and not stopped:
        failed += in_parallel(args, job, [p for p in later if starts_from(args, *p)],
                              "benchmark, from 3 UAVs")
    waiting = [] if stopped else [p for p in later if starts_from(args, *p) == ""]
    for variant, num_agents, seed in waiting:  # after a signal, the sentence says it all
        print(f"not run: {variant}, N = {num_agents}, seed {seed}: its 3-UAV run did not finish")
    return failed


# ---------------------------------------------------------------------- the cluster hand-off
def print_commands(args, plan, argv):
    """The runs not finished yet, as command lines (--print-commands) or as a Slurm array job
    (--print-sbatch); what is left out is said on stderr, so that stdout stays runnable."""
    todo, _, elsewhere = still_to_run(args, plan)
    done = len(plan) - len(todo) - len(elsewhere)
    waiting = [p for p in todo if starts_from(args, *p) == ""]
    if done:
        print(f"{done} runs finished before: not printed", file=sys.stderr)
    if elsewhere:
        print(f"{len(elsewhere)} runs running in another sweep: not printed", file=sys.stderr)
    if waiting:
        print(f"{len(waiting)} runs start from 3-UAV runs that have not finished: print the "
              "commands again once they have", file=sys.stderr)
    why_not = {p: in_the_way(run_folder(args, *p)) for p in todo if p not in waiting}
    for why in filter(None, why_not.values()):
        print(f"not printed: {why}: move it away to run it", file=sys.stderr)
    ready = [p for p, why in why_not.items() if not why]
    if ready and args.print_sbatch:
        print(sbatch_script(args, ready, argv))
    elif ready:
        print("\n".join(shlex.join(command(args, *p, python="python")) for p in ready))


def sbatch_script(args, plan, argv):
    """A Slurm array job with one task per run of the plan, each the command --print-commands
    prints; --report-only then builds the table and the report from their folders."""
    cases = [f"  {i}) {shlex.join(command(args, *p, python='python'))} ;;"
             for i, p in enumerate(plan)]
    collect = [a for a in argv  # the flag as typed: argparse also takes --print-sb, ...
               if not (a.startswith("--print-s") and "--print-sbatch".startswith(a))]
    report = shlex.join(["python", "benchmark.py", *collect])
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

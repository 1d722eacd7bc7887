"""The lab sheet's trainings (docs/lab.md): each script's short training, a flag of the transformer
and each code change the sheet asks a student to make, over seeds 1-5, into lab.json (RECORDS).

A code change is a list of (the line as the script has it, what the student writes instead),
applied to a copy of the script in a scratch folder beside copies of the files it imports; the
repository's files are never touched. A run whose eval.json exists is not run again, so a stopped
lab resumes where it stopped.
"""

import concurrent.futures
import csv
import json
import math
import os
import shutil
import signal
import sys
import tempfile

from benchmarking import fail, rows, sweep
from training_run import write_text

RECORDS = "lab.json"
"""the lab's records: in --output-dir, or beside --results in its results/ (the committed one)"""
SHORT_TRAINING = ("--total-episodes 2400 --learning-starts 5000 --update-every 25"
                  " --eval-episodes 50 --no-capture-gif --eval-num-agents").split()
"""a training of well under a minute of CPU that learns: 2,200 update rounds (4 per 100 env steps,
to learn in fewer steps), each script's defaults otherwise (the tests' learning bars run it too)"""
SHORT_TRAINING_OF = {"graph_transformer_maddpg": ["--batch-size", "64", "--update-every", "10"]}
"""where a script learns more in that time with smaller, more frequent rounds (the transformer):
these flags take the place of SHORT_TRAINING's own"""
SEEDS = (1, 2, 3, 4, 5)
IMPORTED = ("env_wargame.py", "training_run.py")
"""what a script imports from the repository, copied beside a changed script"""
ATTENTION = "graph_transformer_maddpg"
FAST = SHORT_TRAINING_OF[ATTENTION]
EXERCISES = {  # name: (script, flags, code change)
    **{script: (script, SHORT_TRAINING_OF.get(script, []), []) for script in
       ("maddpg", "rmaddpg", "graph_maddpg", "graph_transformer_maddpg")},
    "transformer_common_flags": (ATTENTION, [], []),  # exercise 3: the others' rounds
    "policy_delay_1": (ATTENTION, [*FAST, "--policy-delay", "1"], []),
    "eq2_as_printed": (ATTENTION, FAST, [(
        '        weights = scores.masked_fill(~in_reach, float("-inf")).softmax(dim=-2)'
        '  # Eq. (2), over j',
        '        weights = scores.masked_fill(~in_reach, 0.0)  # Eq. (2) as printed: no exp\n'
        '        weights = weights / weights.sum(dim=-2, keepdim=True)')]),
    "no_edge_features": (ATTENTION, FAST, [(
        '        e = self.W_e(graph["edges"]).unflatten(-1, heads)  # e_ij: [..., i, j, h, d]',
        '        e = 0 * self.W_e(graph["edges"]).unflatten(-1, heads)  # no edge features')]),
    "no_target_networks": ("maddpg", [], [
        ('                    next_actions, _ = target_actor(batch["next_obs"])'
         '  # a\'_j = mu\'_j(o\'_j), all j',
         '                    next_actions, _ = actor(batch["next_obs"])  # the online actor'),
        ('                    next_q = target_critic(batch["next_critic_obs"], next_actions)'
         '  # [batch, N]',
         '                    next_q = critic(batch["next_critic_obs"], next_actions)'
         '  # the online critic')]),
}
"""the sheet's runs: each script's short training, then the exercises that change one thing"""


def changed_source(script, change):
    """The text of <script>.py with the code change made; a line the script no longer has exactly
    once ends the lab in one sentence (the sheet would have gone stale)."""
    with open(os.path.join(rows.ROOT, f"{script}.py"), encoding="utf-8") as f:
        text = f.read()
    for old, new in change:
        if text.count(old + "\n") != 1:
            fail(f"{script}.py no longer has this line of the lab sheet exactly once: "
                 f"{old.strip()!r}")
        text = text.replace(old + "\n", new + "\n")
    return text


def command(name, seed="S"):
    """The exercise's command line, as the sheet prints it: SHORT_TRAINING, the exercise's values
    in the place of its own (each flag once), then the exercise's other flags."""
    script, flags, _ = EXERCISES[name]
    given, short = dict(zip(flags[::2], flags[1::2])), list(SHORT_TRAINING)  # flag: value
    for i, word in enumerate(short[:-1]):
        if word in given:
            short[i + 1] = given.pop(word)
    return [f"{script}.py", *short, *[w for pair in given.items() for w in pair], "--seed",
            str(seed)]


def train(name, seed, folder):
    """One short training into `folder`, the script changed where the exercise says so in a
    scratch folder of its own: (the finished run folder or None, the CPU seconds of its process,
    its output's end). CPU seconds, not wall: a core's minutes, however many runs share the
    machine. After Ctrl-C or SIGTERM (sweep.stop) no run starts; a run alive in another lab on
    this folder is left to it (its marker, as the sweep's)."""
    script, _, change = EXERCISES[name]
    if sweep.stopped or sweep.running_elsewhere(folder):
        return None, None, ""
    os.makedirs(folder, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="lab-") as scratch, tempfile.TemporaryFile("w+") as log:
        where = rows.ROOT
        if change:
            where = scratch
            for imported in IMPORTED:
                shutil.copy(os.path.join(rows.ROOT, imported), scratch)
            write_text(os.path.join(scratch, f"{script}.py"), changed_source(script, change))
        argv = [sys.executable, *command(name, seed), "--output-dir", os.path.abspath(folder)]
        _, cpu = sweep.supervised(folder, argv, log, cwd=where)  # rows.finished says the rest
        log.seek(0)
        output = log.read()[-1200:]
    return rows.finished(folder), cpu, output


def training_curve(run_dir):
    """What the sheet asks a student to read off a run's progress.csv: each loss at its last row
    and at its largest (with that row's episode), and the training bar's team return at the end."""
    with open(os.path.join(run_dir, "progress.csv"), newline="") as f:
        progress = list(csv.DictReader(f))
    found = {"team_return_at_end": round(float(progress[-1]["team_return"]), 1)}
    for loss in ("critic_loss", "actor_loss"):
        computed = [(float(row[loss]), int(row["episode"])) for row in progress
                    if math.isfinite(float(row[loss]))]
        largest = max(computed)
        found[loss] = {"at_end": round(computed[-1][0], 2), "largest": round(largest[0], 2),
                       "largest_at_episode": largest[1]}
    return found


def read_timings(path):
    """The lab's CPU seconds so far, {run: seconds}; a file of another shape ends the lab in one
    sentence before any run starts (the next write would replace it)."""
    if not os.path.exists(path):
        return {}
    try:
        seconds = sweep.read_json(path)
    except (OSError, ValueError) as error:  # JSON's and UTF-8's errors are ValueErrors
        fail(f"{path} cannot be read as the lab's CPU seconds ({error.__class__.__name__}): move "
             "it away to start new ones")
    if not (isinstance(seconds, dict) and all(
            type(v) in (int, float) and v >= 0 for v in seconds.values())):
        fail(f"{path} holds no CPU seconds by run, as the lab writes them: move it away to start "
             "new ones")
    return seconds


def lab(output_dir, workers, results_path):
    """Every run of the sheet not finished in <output_dir>/lab, `workers` side by side; then the
    records at results_path, once every run has finished. Ctrl-C or SIGTERM: the runs under way
    save and stop, no other starts, their scratch copies go, one sentence, exit status 130."""
    plan = [(name, seed) for seed in SEEDS for name in EXERCISES]
    folder = {run: os.path.join(output_dir, "lab", f"{run[0]}__s{run[1]}") for run in plan}
    timings = os.path.join(output_dir, "lab", "cpu_seconds.json")
    seconds = read_timings(timings)
    todo = [run for run in plan if not rows.finished(folder[run])]
    os.makedirs(os.path.dirname(timings), exist_ok=True)
    handlers = {s: signal.signal(s, sweep.stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            futures = {pool.submit(train, *run, folder[run]): run for run in todo}
            for future in concurrent.futures.as_completed(futures):
                run = futures[future]
                done, cpu, log = future.result()
                if done:
                    seconds[os.path.basename(folder[run])] = round(cpu, 1)
                    write_text(timings, json.dumps(seconds, indent=1))
                if cpu is not None and not sweep.stopped:  # a run that started, and not stopped
                    print(f"{run[0]}, seed {run[1]}: "
                          + (f"{cpu:.0f} s of CPU" if done else f"failed\n{log}"))
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    if sweep.stopped:
        print(f"benchmark.py: the lab stopped by {signal.Signals(sweep.stopped[0]).name}: the runs "
              "under way saved their model.pt and stopped, no other run started; the same command "
              "goes on from there", file=sys.stderr)
        return 130
    unfinished = [run for run in plan if not rows.finished(folder[run])]
    if unfinished:
        elsewhere = sum(sweep.running_elsewhere(folder[run]) for run in unfinished)
        print(f"{len(unfinished)} runs of the lab did not finish ({elsewhere} of them running in "
              f"another lab): no {results_path} written")
        return 1
    records = {}
    for name, (_, _, change) in EXERCISES.items():
        done = {seed: rows.finished(folder[name, seed]) for seed in SEEDS}
        runs = {seed: sweep.read_json(os.path.join(d, "eval.json")) for seed, d in done.items()}
        curves = {seed: training_curve(d) for seed, d in done.items()}
        records[name] = {
            "command": " ".join(["python", *command(name)]),
            "change": [list(pair) for pair in change],
            "score": {s: round(r["normalized_score"], 3) for s, r in runs.items()},
            "success": {s: round(r["success_rate"], 2) for s, r in runs.items()},
            "collisions": {s: round(r["collisions"], 2) for s, r in runs.items()},
            "cpu_seconds": {s: seconds.get(f"{name}__s{s}") for s in SEEDS},
            **{key: {s: c[key] for s, c in curves.items()} for key in curves[SEEDS[0]]}}
    os.makedirs(os.path.dirname(os.path.abspath(results_path)), exist_ok=True)
    write_text(results_path, json.dumps(records, indent=1) + "\n")
    print(f"lab records written to {results_path}")
    return 0

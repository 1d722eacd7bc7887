"""What a sweep runs: Table 1's rows (a script and its flags), the plan of runs over UAV counts and
seeds, each run's folder and command line, and the Args a row trains with."""

import ast
import csv
import dataclasses
import functools
import glob
import hashlib
import json
import math
import os
import re
import runpy
import sys

import training_run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ZERO_SHOT = ["--eval-num-agents", "6", "9"]
VARIANTS = {  # the rows of Table 1: a script and its flags
    "MADDPG": ("maddpg", []),
    "RMADDPG": ("rmaddpg", []),
    "Graph": ("graph_maddpg", ZERO_SHOT),
    "GT on critic": ("graph_transformer_maddpg", ["--no-actor-transformer", *ZERO_SHOT]),
    "GT on actor": ("graph_transformer_maddpg", ["--no-critic-transformer", *ZERO_SHOT]),
    "GT on critic and actor": ("graph_transformer_maddpg", ZERO_SHOT),
    # the controlled rows: each one flag of the transformer script away from the full method
    "GT script, graph filters": ("graph_transformer_maddpg",
                                 ["--no-actor-transformer", "--no-critic-transformer", *ZERO_SHOT]),
    "GT script, no RNN": ("graph_transformer_maddpg", ["--no-rnn", *ZERO_SHOT]),
}
MEMORY_WORLD = ["--target-report-every", "25"]
"""the world where memory matters (docs/memory.md): targets reported every 25 steps"""
MEMORY_PAIRS = [("MADDPG", "RMADDPG"), ("GT script, no RNN", "GT on critic and actor")]
"""the paper's two RNN claims: each a row without memory and its twin with it"""
MEMORY_ROWS = {f"{row}, memory world": (VARIANTS[row][0], [
    *MEMORY_WORLD, *[f for f in VARIANTS[row][1] if f not in ZERO_SHOT], "--eval-num-agents"])
    for pair in MEMORY_PAIRS for row in pair}
"""those rows again on that world, on 3 UAVs only (no zero-shot columns): their own small table"""
TABLE_1 = list(VARIANTS)
"""the rows of Table 1 (the paper's, and the controlled ones)"""
VARIANTS |= MEMORY_ROWS
GRAPH_SCRIPTS = ("graph_maddpg", "graph_transformer_maddpg")
"""the scripts whose networks act for any N: at scale their rows run the curriculum"""
CURRICULUM_NUM_AGENTS = 6
FAR_NUM_AGENTS = (12, 15, 20)
"""where a graph row's 6-UAV network is evaluated as it is, beyond the paper's 9 (docs/scale.md)"""
CURRICULUM = ("--max-steps 50 --total-episodes 12000 --noise-start 0.05 --policy-delay 1"
              f" --eval-num-agents 3 9 {' '.join(map(str, FAR_NUM_AGENTS))}").split()
"""a graph row at scale (docs/scale.md): on 6 UAVs from its 3-UAV run, in episodes of 50
steps, with little noise, the actor stepped every round"""
TRAINED_NETWORKS = [("MADDPG", 3, 1), ("RMADDPG", 3, 1), ("Graph", 3, 1),
                    ("GT on critic and actor", 3, 1), ("GT on critic and actor", 6, 1)]
"""the runs whose actors the report keeps in results/networks/: seed 1 of each script's default
on 3 UAVs, and the curriculum's 6-UAV network (the lab reads them; --eval-only runs them)"""
QUICK = ("--no-capture-gif --total-episodes 64 --learning-starts 256 --batch-size 64"
         " --buffer-size 2000 --update-every 50 --eval-episodes 4 --eval-max-steps 20").split()
"""a budget that still makes update rounds, for tests and for a first look at the pipeline"""


def plan(variants, seeds, num_agents, seeds_at_scale=None):
    """The runs (row, N, seed): 3 UAVs first, seed by seed, so that a sweep stopped half way has
    every row at its first seeds; then the first `seeds_at_scale` seeds (all by default) on more."""
    runs = [(v, n, s) for n in num_agents if n == 3 for s in seeds for v in variants]
    return runs + [(v, n, s) for s in seeds[:seeds_at_scale] for v in variants
                   for n in counts_at_scale(v, num_agents)]


def evaluation_budget(args):
    """(episodes, steps) of the scripts' evaluation: theirs, or the quick budget's with --quick."""
    return (4, 20) if args.quick else (100, 100)


def slug(variant):
    return variant.lower().replace(",", "").replace(" ", "_")


def run_name(variant, num_agents, seed):
    """One run of the plan's name: its folder's, and its record's in results/runs.json."""
    return f"{slug(variant)}__n{num_agents}__s{seed}"


def run_folder(args, variant, num_agents, seed):
    """The folder of one run of the plan, `<run name>__<tag>`: the tag is a short hash of what the
    run trains with (defining_args), so that a run of yesterday's defaults, of --quick's budget or
    from another 3-UAV run has a folder of its own, which no sweep touches again. The script makes
    its own run folder inside it."""
    tag = tag_of(defining_args(args, variant, num_agents, seed))
    return os.path.join(args.output_dir, "runs", f"{run_name(variant, num_agents, seed)}__{tag}")


def tag_of(defining):
    """The short hash of a run's defining Args that ends its folder's name."""
    return hashlib.sha256(json.dumps(defining, sort_keys=True).encode()).hexdigest()[:8]


NOT_TRAINING = {*training_run.RUN_FIELDS, "seed", "num_agents", "threads", "cuda", "capture_gif"}
"""the Args that say which run of a row it is (the run's name has its seed and N), where it
writes, or how it ran (threads, device, GIF): the rest define what it trained"""


ADDED_SINCE = {"target_slots": 3, "target_tokens": False}
"""Args added since the records began, at the value that trains what the runs before them trained:
a record without one trained with that value, and a run folder's hash leaves it out there, so
that those runs keep their folders and their records"""


def options_gone(recorded, today):
    """The Args a record or a run folder holds that its script no longer has (the options that
    moved to scale/), as `name value against none`, where their value is not the one that trains
    what today's script trains (ADDED_SINCE, the world before its options)."""
    before = training_run.WORLD_BEFORE_ITS_OPTIONS | ADDED_SINCE
    return [f"{k} {recorded[k]} against none" for k in sorted(recorded.keys() & before.keys())
            if k not in today and recorded[k] != before[k]]


def defining_args(args, variant, num_agents, seed):
    """What a run of the plan trains with: its row's Args with the plan's flags as the script reads
    them today, less NOT_TRAINING; and for a stage at scale, the folder of the 3-UAV run it starts
    from."""
    today = training_args(variant, tuple(plan_flags(args, variant, num_agents)))
    defining = {k: v for k, v in today.items() if k not in NOT_TRAINING
                and not (k in ADDED_SINCE and v == ADDED_SINCE[k])}
    if num_agents != 3 and curriculum(variant):
        defining["starts_from"] = os.path.basename(run_folder(args, variant, 3, seed))
    return defining


RUN_FOLDER_NAME = re.compile(r"(?P<row>\w+)__n(?P<n>\d+)__s(?P<seed>\d+)__(?P<tag>[0-9a-f]{8})")
"""a run folder of the plan: `<run name>__<tag>` (run_folder)"""


def not_its_run(run_dir, trained_with):
    """Why the run in run_dir, a script's folder inside a run folder of the plan, is not the run
    its folder's name says (another row, N or seed; Args that hash to another tag), or None, as it
    is for any other folder. A link to another row's run, or an args.json edited after the run,
    would otherwise put its numbers under this row."""
    named = RUN_FOLDER_NAME.fullmatch(os.path.basename(os.path.dirname(run_dir)))
    variant = named and {slug(v): v for v in VARIANTS}.get(named["row"])
    if not variant:
        return None
    num_agents, seed = int(named["n"]), int(named["seed"])
    recorded = training_run.WORLD_BEFORE_ITS_OPTIONS | ADDED_SINCE | trained_with
    if (recorded.get("num_agents"), recorded.get("seed")) != (num_agents, seed):
        return (f"its args.json is of N = {recorded.get('num_agents')}, seed "
                f"{recorded.get('seed')}, not of the folder's N = {num_agents}, seed {seed}")
    defining = {k: recorded.get(k) for k in training_args(variant) if k not in NOT_TRAINING
                and not (k in ADDED_SINCE and recorded.get(k) == ADDED_SINCE[k])}
    starts = [{}]
    if num_agents != 3 and curriculum(variant):  # init_from: <3-UAV run folder>/<run>/model.pt,
        run = os.path.dirname(recorded.get("init_from") or "")  # that folder here, or restored
        beside = os.path.join(os.path.dirname(os.path.dirname(run_dir)),  # under another name
                              f"{run_name(variant, 3, seed)}__*", os.path.basename(run))
        starts = [{"starts_from": os.path.basename(os.path.dirname(folder))}
                  for folder in [run, *glob.glob(beside)]]
    if options_gone(recorded, defining) or all(tag_of(defining | start) != named["tag"]
                                               for start in starts):
        return f"its args.json is not of the {variant} run its folder's name says ({named['tag']})"
    return None


EVAL_FIELDS = {"num_agents", "team_return", "normalized_score", "success_rate",
               "steps_to_goal_mean", "by_num_agents"}
"""what the table and the claims read of a finished run's eval.json"""
NUMBERS = {"team_return", "normalized_score", "success_rate"}
MAYBE_NUMBERS = {"steps_to_goal_mean", "decision_ms", "coverage_at_end", "target_gap_at_end",
                 "speed_at_end"}
"""the fields of an evaluation that the tables compute with: finite numbers, and those that may
be missing or null (steps_to_goal_mean: no episode reached the goal)"""
PROGRESS_NUMBERS = ("episode", "team_return", "wall_time")
"""the progress.csv columns the curves and the tables compute with (sps too, where it is)"""
_said = set()  # run folders that could not be read, said once each


def finished(folder):
    """The run's folder (the script's own sub-folder) once its eval.json, args.json and
    progress.csv can be read, else None. One that cannot is said once on stderr and counts as not
    finished, so that it runs again."""
    done = sorted(glob.glob(os.path.join(folder, "*", "eval.json")))
    if not done:
        return None
    run_dir = os.path.dirname(done[-1])
    problem, fate = unreadable(run_dir), "it counts as not finished and runs again"
    if not problem:
        problem, fate = foreign(run_dir), "it is not counted, and left as it is"
    if problem and run_dir not in _said:
        _said.add(run_dir)
        print(f"{run_dir}: {problem}: {fate}", file=sys.stderr)
    return None if problem else run_dir


def foreign(run_dir):
    """not_its_run for a finished run's folder whose args.json reads."""
    with open(os.path.join(run_dir, "args.json")) as f:
        return not_its_run(run_dir, json.load(f))


def in_the_way(folder):
    """Why a run of the plan cannot go into its folder, or None: a file or a link to nothing in
    its place, or a finished run there that is not the one its name says (foreign), which a run
    of the row would be written beside."""
    if os.path.islink(folder) and not os.path.exists(folder):
        return f"{folder} is a link to {os.readlink(folder)}, which does not exist"
    if os.path.lexists(folder) and not os.path.isdir(folder):
        return f"{folder} is a file"
    done = sorted(glob.glob(os.path.join(folder, "*", "eval.json")))
    run_dir = done and os.path.dirname(done[-1])
    problem = run_dir and not unreadable(run_dir) and foreign(run_dir)
    return f"{run_dir}: {problem}" if problem else None


def unreadable(run_dir):
    """What is wrong with a finished run's eval.json, args.json or progress.csv, or None."""
    try:
        with open(os.path.join(run_dir, "eval.json")) as f:
            evaluation = json.load(f)
        with open(os.path.join(run_dir, "args.json")) as f:
            trained_with = json.load(f)
        with open(os.path.join(run_dir, "progress.csv"), newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError as error:
        return f"no {os.path.basename(error.filename)}"
    except (OSError, ValueError, csv.Error) as error:  # JSON's and UTF-8's errors are ValueErrors
        return f"cannot read its files ({error.__class__.__name__})"
    if not isinstance(trained_with, dict):
        return f"its args.json holds a JSON {type(trained_with).__name__}, not a run's Args"
    if not isinstance(evaluation, dict) or not EVAL_FIELDS <= evaluation.keys():
        return "its eval.json lacks a field of " + ", ".join(sorted(EVAL_FIELDS))
    by_n = evaluation["by_num_agents"]
    if not isinstance(by_n, dict) or not all(isinstance(e, dict) for e in by_n.values()):
        return "its eval.json has a by_num_agents that is not evaluations by UAV count"
    for where, each in [("", evaluation), *((f" at N = {n}", e) for n, e in by_n.items())]:
        problem = not_numbers(each)
        if problem:
            return f"its eval.json{where} has {problem}"
    if not rows or not set(PROGRESS_NUMBERS) <= rows[0].keys():
        return "its progress.csv has no rows"
    for row in rows:
        for column in (*PROGRESS_NUMBERS, "sps"):
            if (column in row or column != "sps") and not finite_number(row[column]):
                return f"its progress.csv has {row[column]!r} for {column}, not a number"
    return None


def finite_number(text):
    """Whether a progress.csv cell reads as a finite number."""
    try:
        return math.isfinite(float(text))
    except (TypeError, ValueError):
        return False


def not_numbers(evaluation):
    """The first field of an evaluation that the tables compute with and that is not a finite
    number where one must be, said as `VALUE for NAME, not a number`, or None."""
    def number(value):
        return type(value) in (int, float) and math.isfinite(value)

    returns = evaluation.get("return_per_agent", [])
    fields = [(name, evaluation.get(name)) for name in sorted(NUMBERS)]
    fields += [(name, evaluation[name]) for name in sorted(MAYBE_NUMBERS)
               if evaluation.get(name) is not None]
    fields += [("return_per_agent", r) for r in (returns if isinstance(returns, list)
                                                 else [returns])]
    return next((f"{value!r} for {name}, not a number" for name, value in fields
                 if not number(value)), None)


def model_of(folder):
    """A finished run's model.pt, or None (not finished, or restored from the records without
    it)."""
    done = finished(folder)
    model = done and os.path.join(done, "model.pt")
    return model if model and os.path.isfile(model) else None


def curriculum(variant):
    """Whether this row's runs at scale start from its 3-UAV networks."""
    return VARIANTS[variant][0] in GRAPH_SCRIPTS


def counts_at_scale(variant, num_agents):
    """The UAV counts other than 3 that this row trains on, when `num_agents` asks for scale."""
    at_scale = [n for n in num_agents if n != 3 and variant not in MEMORY_ROWS]
    return [CURRICULUM_NUM_AGENTS] if at_scale and curriculum(variant) else at_scale


def starts_from(args, variant, num_agents, seed):
    """The model.pt a run starts from: None for a run from scratch, "" while its 3-UAV run has not
    finished."""
    if num_agents == 3 or not curriculum(variant):
        return None
    return model_of(run_folder(args, variant, 3, seed)) or ""


def plan_flags(args, variant, num_agents):
    """The flags the plan adds to a row's own for its run on N UAVs, the checkpoint aside: at scale
    the curriculum (a graph row) or 3 / N of the episodes; --quick's budget."""
    script, _ = VARIANTS[variant]
    flags = []
    if num_agents != 3 and curriculum(variant):
        flags = CURRICULUM
    elif num_agents != 3:
        # 3 / N of the episodes: a step of N UAVs costs N / 3 times one of 3 or more, so a run is
        # not much longer
        episodes = script_defaults(script, "total_episodes")["total_episodes"] * 3 // num_agents
        flags = ["--total-episodes", str(episodes)]
    return [*flags, *(QUICK if args.quick else [])]


def command(args, variant, num_agents, seed, python=sys.executable):
    """The run's command line; call it once starts_from() is not ""."""
    script, flags = VARIANTS[variant]
    if num_agents != 3:  # zero-shot columns come from the runs trained on 3 UAVs
        flags = [f for f in flags if f not in ZERO_SHOT]
    checkpoint = starts_from(args, variant, num_agents, seed)
    start = ["--init-from", checkpoint] if checkpoint else []
    return [python, script_path(script), *flags, *start, "--num-agents", str(num_agents),
            "--seed", str(seed), "--exp-name", slug(variant), "--output-dir",
            run_folder(args, variant, num_agents, seed), *plan_flags(args, variant, num_agents)]


def script_path(script):
    """A script's path from the working folder: runs started from anywhere find the scripts, and
    every folder a run is given is read against that one working folder."""
    return os.path.relpath(os.path.join(ROOT, f"{script}.py"))


def script_defaults(script, *names):
    """The defaults of these Args fields of a script, read from its source (sized for 3 UAVs)."""
    with open(os.path.join(ROOT, f"{script}.py")) as f:
        tree = ast.parse(f.read())
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args").body
    return {a.target.id: ast.literal_eval(a.value) for a in body
            if isinstance(a, ast.AnnAssign) and a.target.id in names}


@functools.cache
def training_args(variant, more_flags=()):
    """The Args a row trains with, on 3 UAVs or with the plan's flags for a run (plan_flags), as its
    script's own parse_args reads them (the evaluation's fields and the run's name left out)."""
    script, flags = VARIANTS[variant]
    path = os.path.join(ROOT, f"{script}.py")
    found = runpy.run_path(path, run_name=script)
    values = dataclasses.asdict(training_run.parse_args(
        path, found["Args"], found["SIZE_AGNOSTIC"], found["NETWORK_ARGS"],
        [*flags, *more_flags]))
    return {k: v for k, v in values.items() if k != "exp_name" and not k.startswith("eval_")}


def args_apart(variant, other):
    """The Args that two rows train with differently, `name this against that`, for the fields of
    both scripts."""
    def text(value):
        return f"{value:,}" if type(value) is int else str(value)

    mine, theirs = training_args(variant), training_args(other)
    apart = [f"{name} {text(mine[name])} against {text(theirs[name])}"
             for name in sorted(mine.keys() & theirs.keys()) if mine[name] != theirs[name]]
    return ", ".join(apart) or "none"

"""Helpers to run the algorithm scripts, in-process (fast) or as a subprocess (exit codes)."""

import concurrent.futures
import contextlib
import glob
import inspect
import io
import json
import os
import pathlib
import runpy
import subprocess
import sys

import numpy as np
import pytest

import training_run
from benchmarking.lab import SHORT_TRAINING, SHORT_TRAINING_OF

ROOT = pathlib.Path(__file__).resolve().parent.parent
ALGORITHMS = [name for name in ("maddpg", "rmaddpg", "graph_maddpg", "graph_transformer_maddpg")
              if (ROOT / f"{name}.py").exists()]
TINY = ("--no-capture-gif --total-episodes 32 --num-envs 16 --learning-starts 256 --batch-size 64"
        " --buffer-size 2000 --update-every 50 --eval-episodes 4 --eval-max-steps 20").split()
TINY += ["--eval-num-agents"]  # no zero-shot evaluation: the tests that want one ask for it
"""a budget that still makes about ten update rounds: 800 env steps, learning from step 256, one
round per 50"""


def changed_lines(a, b):
    """What `diff a.py b.py | grep -c '^[<>]'` prints: removed plus added lines."""
    out = subprocess.run(["diff", str(ROOT / f"{a}.py"), str(ROOT / f"{b}.py")],
                         capture_output=True, text=True)
    return sum(line.startswith(("<", ">")) for line in out.stdout.splitlines())


def run_in_process(script, *flags):
    """Run ROOT/<script>.py as __main__ with these flags; returns the SystemExit code (0 when it
    just ends)."""
    try:
        run_for_globals(script, *flags)
        return 0
    except SystemExit as stop:
        return stop.code


def run_for_globals(script, *flags):
    """Run ROOT/<script>.py as __main__ and return its globals at the end (the buffer, the networks,
    ...)."""
    argv = sys.argv
    sys.argv = [f"{script}.py", *flags]
    try:
        return runpy.run_path(str(ROOT / f"{script}.py"), run_name="__main__")
    finally:
        sys.argv = argv


def run_subprocess(script, *flags, **kwargs):
    return subprocess.run([sys.executable, str(ROOT / f"{script}.py"), *flags], cwd=ROOT,
                          capture_output=True, text=True, **kwargs)


def only_run_dir(output_dir):
    runs = glob.glob(os.path.join(output_dir, "*"))
    assert len(runs) == 1, runs
    return runs[0]


def read_json(path):
    with open(path) as f:
        return json.load(f)


@pytest.fixture(params=ALGORITHMS)
def algorithm(request):
    return request.param


def learns(item):
    """Whether a test is a learning test: it takes the short_trainings fixture as an argument."""
    return "short_trainings" in inspect.signature(item.obj).parameters


def pytest_collection_modifyitems(items):
    """The learning tests last: their trainings run beside the other tests (short_trainings)."""
    items.sort(key=learns)  # a stable sort: the others stay in their order


@pytest.fixture(scope="session", autouse=True)
def short_trainings(request, tmp_path_factory):
    """SHORT_TRAINING of each script whose learning test is in this session (tests/test_<script>.py
    asks for it), two at a time in subprocesses started with the session's first test, so that
    they use the core the other tests leave idle: {script: a future of (the finished process, its
    output folder)}."""
    out = tmp_path_factory.mktemp("short_trainings")
    wanted = {item.module.__name__.removeprefix("test_") for item in request.session.items
              if learns(item)}

    def train(script):
        flags = [*SHORT_TRAINING, *SHORT_TRAINING_OF.get(script, []), "--output-dir",
                 str(out / script)]
        done = run_subprocess(script, *flags, timeout=1200)
        return done, out / script

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        yield {script: pool.submit(train, script) for script in ALGORITHMS if script in wanted}


def short_training_score(short_trainings, script):
    """The normalised score of a script's short training on 3 UAVs, once it has finished."""
    done, folder = short_trainings[script].result()
    assert done.returncode == 0, done.stderr[-2000:]
    return read_json(os.path.join(only_run_dir(folder), "eval.json"))["normalized_score"]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """One tiny training run per script, shared by the tests that only read its outputs."""
    cache = {}

    def get(script):
        if script not in cache:
            out = tmp_path_factory.mktemp(script)
            with contextlib.redirect_stdout(open(os.devnull, "w")):
                assert run_in_process(script, *TINY, "--output-dir", str(out)) == 0
            cache[script] = only_run_dir(out)
        return cache[script]

    return get


def run_watching_the_critic_steps(algorithm, monkeypatch, *flags):
    """A TINY run of the script; returns its globals and, taken just before each critic step (the
    first step of every update round), copies of the online and target networks' parameters."""
    taken, init = [], training_run.TrainingRun.__init__

    def init_and_watch(self, args, variant, modules, policy_factory):
        init(self, args, variant, modules, policy_factory)
        nets = ("actor", "critic", "target_actor", "target_critic")

        def take(optimizer, *_):
            taken.append({n: [p.detach().clone() for p in modules[n].parameters()] for n in nets})

        modules["critic_optimizer"].register_step_pre_hook(take)

    monkeypatch.setattr(training_run.TrainingRun, "__init__", init_and_watch)
    with contextlib.redirect_stdout(io.StringIO()):
        found = run_for_globals(algorithm, *TINY, *flags)
    return found, taken


def assert_each_transition_keeps_the_step_before(finished, fields):
    """The recurrent scripts step the actor from the step before in an update (so the gradient
    reaches what it wrote into its state): each transition's prev_<field> is <field> of the row one
    step earlier of the same copy (E rows up the ring, which a TINY run never wraps), zero at an
    episode's first step, which first_step flags."""
    buffer, args, filled = finished["buffer"], finished["args"], finished["buffer_filled"]
    first = (np.arange(filled) // args.num_envs) % args.max_steps == 0
    assert (buffer["first_step"][:filled] == first).all()
    later = np.flatnonzero(~first)
    for field in fields:
        kept = buffer["prev_" + field][:filled]
        assert (kept[first] == 0).all(), field
        assert (kept[later] == buffer[field][later - args.num_envs]).all(), field


def assert_targets_start_from_the_stored_next_states(finished, nets=("actor", "critic")):
    """Only the online networks with a state step while acting; the target networks start from
    their next states (R2D2's stored state): next_<net>_h of a transition is <net>_h of the row one
    step later of the same copy (E rows down the ring), and never zero, as a GRU's output after a
    step."""
    buffer, args, filled = finished["buffer"], finished["args"], finished["buffer_filled"]
    last = (np.arange(filled) // args.num_envs) % args.max_steps == args.max_steps - 1
    within = np.flatnonzero(~last[:filled - args.num_envs])
    for net in nets:
        stored_next = buffer[f"next_{net}_h"][:filled]
        assert (stored_next[within] == buffer[f"{net}_h"][within + args.num_envs]).all(), net
        assert (np.abs(stored_next).sum(axis=(1, 2)) > 0).all(), net
    assert not any(key.startswith("next_target") for key in buffer)

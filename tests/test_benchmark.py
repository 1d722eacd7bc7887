"""benchmark.py: the quick sweep end to end, resuming, printed commands, a failed run that spares
the rest, and the report with the paper's claims checked."""

import contextlib
import csv
import io
import json
import os
import pathlib
import platform
import re
import runpy
import shlex
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import benchmark
import env_wargame
from benchmarking import (attention, claims, cost, lab, memory, planners, report, rows, sweep,
                          tables)
from conftest import ROOT, TINY

ROWS = ["MADDPG", "GT on critic and actor"]


def folder(out, variant, num_agents=3, seed=1, budget=("--quick",)):
    """The folder of a run of the plan in --output-dir out, of the quick sweep by default
    (rows.run_folder: its name says what it trains with)."""
    args = benchmark.parse_args([*budget, "--output-dir", str(out)])
    return pathlib.Path(rows.run_folder(args, variant, num_agents, seed))


def run_sweep(out, *flags, variants=ROWS):
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        argv = ["--quick", "--seeds", "1", "--workers", "2", "--output-dir", str(out)]
        code = benchmark.main([*argv, "--variants", *variants, *flags])
    return code, stdout.getvalue()


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("benchmark")
    return out, *run_sweep(out, "--results", str(out / "RESULTS.md"))


def test_quick_sweep_writes_runs_curves_and_table(quick):
    out, code, printed = quick
    assert code == 0
    for variant in ROWS:
        run = folder(out, variant)
        assert rows.finished(str(run)) and not (run / sweep.RUNNING).exists()
    for name in report.FIGURES:
        assert (out / name).is_file()
    table = (out / "table.md").read_text()
    assert all(f"| {row} |" in table for row in [*ROWS, "oracle", "random"])
    assert "zero-shot" in table  # the graph transformer was also evaluated on 6 and 9 UAVs


def test_a_second_sweep_skips_finished_runs(quick):
    out, _, _ = quick
    before = sorted(os.listdir(folder(out, "MADDPG")))
    code, printed = run_sweep(out)
    assert code == 0 and "2 finished before, 0 to run" in printed
    assert sorted(os.listdir(folder(out, "MADDPG"))) == before
    # nor are they handed to GNU parallel or a Slurm array again
    for flag in ("--print-commands", "--print-sbatch"):
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            argv = ["--quick", "--seeds", "1", "--output-dir", str(out), "--variants", *ROWS]
            assert benchmark.main([*argv, flag]) == 0
        assert stdout.getvalue() == "" and "2 runs finished before" in stderr.getvalue()


def test_a_second_sweep_leaves_a_run_in_progress_to_the_first(tmp_path):
    run = folder(tmp_path, "MADDPG")
    run.mkdir(parents=True)
    # this test's process: alive
    (run / sweep.RUNNING).write_text(f"{platform.node()} {os.getpid()}\n")
    code, printed = run_sweep(tmp_path, variants=["MADDPG"])
    assert code == 0 and "0 finished before, 1 running in another sweep, 0 to run" in printed
    assert sorted(os.listdir(run)) == [sweep.RUNNING]


def test_a_run_in_progress_is_not_restored_from_its_record(quick, tmp_path):
    """A report written while a sweep runs leaves a running run's folder to it: its record (of an
    earlier run) would count as the run finished, and a stage at scale would start from it."""
    out, _, _ = quick
    (tmp_path / "results").mkdir()
    shutil.copy(out / "results" / sweep.QUICK_RECORDS, tmp_path / "results")
    run = folder(tmp_path, "MADDPG")
    run.mkdir(parents=True)
    (run / sweep.RUNNING).write_text(f"{platform.node()} {os.getpid()}\n")
    code, _ = run_sweep(tmp_path, "--results", str(tmp_path / "RESULTS.md"), "--report-only",
                        variants=["MADDPG"])
    assert code == 0 and sorted(os.listdir(run)) == [sweep.RUNNING]


def test_a_fresh_clone_restores_the_recorded_runs_reports_them_the_same_and_resumes(
    quick, tmp_path
):
    """Run folders are not committed, results/runs.json is: on a clone that has only it, a sweep
    counts the recorded runs as finished and reports them as the machine that ran them did."""
    out, _, printed_there = quick
    (tmp_path / "results").mkdir()
    shutil.copy(out / "results" / sweep.QUICK_RECORDS, tmp_path / "results")
    code, printed = run_sweep(tmp_path, "--results", str(tmp_path / "RESULTS.md"))
    assert code == 0 and "2 runs: 2 finished before, 0 to run" in printed
    def table_rows(text):
        return [line for line in text.splitlines() if line.startswith(tuple(f"| {row} |"
                                                                              for row in ROWS))]

    assert table_rows(printed) == table_rows(printed_there)
    assert not list((tmp_path / "runs").rglob("model.pt"))  # the records hold no networks
    # so a recorded 3-UAV run that its stage on 6 UAVs has to start from trains again, and the
    # stage starts from the new one
    row = "GT on critic and actor"
    code, printed = run_sweep(tmp_path, "--num-agents", "3", "6", "--results",
                              str(tmp_path / "RESULTS.md"), variants=[row])
    assert code == 0 and "2 runs: 0 finished before, 2 to run" in printed
    three, six = (str(folder(tmp_path, row, n)) for n in (3, 6))
    with open(os.path.join(rows.finished(six), "args.json")) as f:
        assert json.load(f)["init_from"] == rows.model_of(three)


def test_a_marker_whose_process_is_gone_does_not_block_the_run(tmp_path):
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True)
    (tmp_path / sweep.RUNNING).write_text(f"{platform.node()} {gone.stdout.strip()}\n")
    assert not sweep.running_elsewhere(str(tmp_path))
    (tmp_path / sweep.RUNNING).write_text(f"another-machine {gone.stdout.strip()}\n")
    assert sweep.running_elsewhere(str(tmp_path))  # its PID cannot be checked from here


def test_re_evaluate_refreshes_eval_json_from_the_checkpoint_and_trains_nothing(quick, tmp_path):
    out, _, _ = quick
    shutil.copytree(folder(out, "MADDPG"), folder(tmp_path, "MADDPG"))
    run_dir = rows.finished(str(folder(tmp_path, "MADDPG")))
    evaluation = os.path.join(run_dir, "eval.json")
    with open(evaluation) as f:
        fresh = json.load(f)
    # an evaluation written before the scripts reported where the UAVs end
    with open(evaluation, "w") as f:
        json.dump({k: v for k, v in fresh.items() if k != "target_gap_at_end"}, f)
    os.utime(evaluation, (1e9, 1e9))
    before = sorted(os.listdir(run_dir))
    # RMADDPG never ran
    code, _ = run_sweep(tmp_path, "--re-evaluate", variants=["MADDPG", "RMADDPG"])
    with open(evaluation) as f:
        again = json.load(f)
    assert code == 0 and again["target_gap_at_end"] == fresh["target_gap_at_end"]
    # the same noise-free episodes, the same model
    assert again["team_return"] == fresh["team_return"]
    # no training, no scratch
    assert os.path.getmtime(evaluation) == 1e9 and sorted(os.listdir(run_dir)) == before
    assert not (folder(tmp_path, "RMADDPG")).exists()


def test_printed_commands_run(tmp_path):
    code, printed = run_sweep(tmp_path, "--print-commands", variants=["Graph"])
    lines = printed.strip().splitlines()
    assert code == 0 and len(lines) == 1 and not (tmp_path / "runs").exists()
    argv = shlex.split(lines[0])
    assert argv[:2] == ["python", "graph_maddpg.py"] and "--eval-num-agents" in argv
    done = subprocess.run([sys.executable, *argv[1:]], cwd=ROOT, capture_output=True)
    assert done.returncode == 0 and rows.finished(str(folder(tmp_path, "Graph")))


def value_of(argv, flag):
    """The value of a flag in a printed command line."""
    return argv[argv.index(flag) + 1]


def test_runs_on_3_uavs_come_first_and_runs_on_more_get_3_over_n_of_the_episodes(tmp_path):
    code, printed = run_sweep(tmp_path, "--print-commands", "--num-agents", "9", "3", "--seeds",
                              "1", "2", variants=["MADDPG"])
    runs = [shlex.split(line) for line in printed.strip().splitlines()]
    assert code == 0 and [value_of(argv, "--num-agents") for argv in runs] == ["3", "3", "9", "9"]
    script_default = runpy.run_path(str(ROOT / "maddpg.py"), run_name="maddpg")["Args"]()
    assert value_of(runs[2], "--total-episodes") == str(script_default.total_episodes // 3)
    # the script's own default (the quick budget's flags come after --num-agents)
    assert "--total-episodes" not in runs[0][: runs[0].index("--num-agents")]


def test_seeds_at_scale_trains_only_the_first_seeds_on_more_uavs(tmp_path):
    code, printed = run_sweep(tmp_path, "--print-commands", "--num-agents", "3", "6", "--seeds",
                              "1", "2", "3", "--seeds-at-scale", "1", variants=["MADDPG"])
    runs = [shlex.split(line) for line in printed.strip().splitlines()]
    assert code == 0
    planned = [(value_of(argv, "--num-agents"), value_of(argv, "--seed")) for argv in runs]
    assert planned == [("3", "1"), ("3", "2"), ("3", "3"), ("6", "1")]


def test_a_graph_row_at_scale_trains_its_3_uav_network_on_6_uavs(quick, tmp_path):
    """The README's curriculum: it waits for the 3-UAV run of its seed, starts from its model.pt,
    its evaluation on 9 UAVs fills the N = 9 column beside the zero-shot one, and a fresh clone
    restores both from the records."""
    out, _, _ = quick
    row, counts = "GT on critic and actor", ["--num-agents", "3", "6", "9"]
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path), "--variants", row]
        assert benchmark.main([*argv, *counts, "--print-commands"]) == 0
    printed = [shlex.split(line) for line in stdout.getvalue().splitlines()]
    assert [value_of(argv, "--num-agents") for argv in printed] == ["3"]  # 6 and 9: one run
    assert "1 runs start from 3-UAV runs that have not finished" in stderr.getvalue()
    three = folder(tmp_path, row)
    shutil.copytree(folder(out, row), three)
    six = folder(tmp_path, row, 6)
    code, printed = run_sweep(tmp_path, *counts, variants=[row])
    assert code == 0 and "2 runs: 1 finished before, 1 to run" in printed
    with open(os.path.join(rows.finished(str(six)), "args.json")) as f:
        trained = json.load(f)
    assert trained["init_from"] == os.path.join(rows.finished(str(three)), "model.pt")
    assert trained["num_agents"] == 6 and trained["noise_start"] == 0.05
    assert trained["eval_num_agents"] == [3, 9, *rows.FAR_NUM_AGENTS]
    line = next(line for line in printed.splitlines() if line.startswith(f"| {row} |"))
    at_nine, far = line.split(" | ")[4:6]
    assert "(3 → 6 UAVs); " in at_nine and at_nine.endswith("zero-shot")
    # the stage's network on 12, 15 and 20: score (success) each
    assert re.fullmatch(r"(-?\d\.\d\d \(\d\.\d\d\)( / )?){3}", far)
    # recorded, both are restored on a fresh clone as today's: the stage started from the 3-UAV
    # run recorded beside it
    assert run_sweep(tmp_path, *counts, "--results", str(tmp_path / "RESULTS.md"),
                     variants=[row])[0] == 0
    fresh = tmp_path / "fresh"
    (fresh / "results").mkdir(parents=True)
    shutil.copy(tmp_path / "results" / sweep.QUICK_RECORDS, fresh / "results")
    code, printed = run_sweep(fresh, *counts, "--results", str(fresh / "RESULTS.md"),
                              variants=[row])
    assert code == 0 and "2 runs: 2 finished before, 0 to run" in printed


@pytest.mark.parametrize("flags, message", [
    ("--seeds-at-scale 0", "--seeds-at-scale: must be a positive integer, got '0'"),
    ("--num-agents 0", "--num-agents: must be an integer in [1, 64], got '0'"),
    ("--variants Bogus", "--variants: invalid choice: 'Bogus'"),
    ("--seeds -1", "--seeds: must be an integer in [0, 2**32), got '-1'"),
    ("--seeds 4294967296", "--seeds: must be an integer in [0, 2**32), got '4294967296'"),
    ("--workers 0", "--workers: must be a positive integer, got '0'"),
    ("--report-only", "--report-only reports the runs in --output-dir {out}, which does not exist"),
    ("--output-dir {tmp}/a-file", "--output-dir {tmp}/a-file is a file, not a folder for the runs"),
    ("--results {tmp}", "--results {tmp} is a folder: give the report's file name"),
    ("--results {tmp}/a-file/RESULTS.md", "--results {tmp}/a-file/RESULTS.md cannot be written"),
    ("--print-commands --seeds 1 1", "--seeds names 1 more than once"),
    ("--num-agents 3 6 3", "--num-agents names 3 more than once"),
    ("--variants MADDPG MADDPG", "--variants names MADDPG more than once"),
    ("--report-only --results {tmp}/R.md", "which does not exist and the records beside --results "
     "{tmp}/R.md hold no run of this plan"),
    ("--num-agents 65", "--num-agents: must be an integer in [1, 64], got '65'"),
    ("--update-cost --num-agents 65", "--num-agents: must be an integer in [1, 64], got '65'"),
    ("--output-dir {tmp}/a-file/runs", "--output-dir {tmp}/a-file/runs cannot be made: "
     "{tmp}/a-file is a file"),
    ("--output-dir {tmp}/dangling", "--output-dir {tmp}/dangling is a link to {tmp}/nowhere, which "
     "does not exist"),
    ("--output-dir=", "--output-dir is empty"),
    ("--results {tmp}/a-folder/R.md", "its plots and records go in {tmp}/a-folder/results, which "
     "is a file"),
    ("--results {tmp}/binary.md", "--results {tmp}/binary.md cannot be read as text "
     "(UnicodeDecodeError)"),
    ("--report-only --print-commands", "--print-commands: not allowed with argument --report-only"),
    ("--planner-probe --quick --num-agents 6", "--planner-probe reads no run of the plan and none "
     "of --num-agents, --output-dir, --quick: give it alone"),
    ("--memory-probe --results {tmp}/R.md", "--memory-probe reads no run of the plan and none of "
     "--output-dir, --results: give it alone"),
    ("--lab --seeds 4", "--lab reads no run of the plan and none of --seeds: give it alone or "
     "with --output-dir, --results, --workers"),
    ("--output-dir {tmp}/with-a-file", "--output-dir {tmp}/with-a-file holds a file "
     "{tmp}/with-a-file/runs where its runs go"),
    ("--report-only --results {tmp}/R.md --output-dir {tmp}/with-a-link", "--output-dir "
     "{tmp}/with-a-link holds {tmp}/with-a-link/runs, a link to {tmp}/nowhere, which does not "
     "exist"),
    ("--lab --output-dir {tmp}/with-a-lab-file", "holds a file {tmp}/with-a-lab-file/lab where"),
    pytest.param("--lab --output-dir /proc/x", "--output-dir /proc/x cannot be made in /proc",
                 marks=pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="Linux's /proc")),
    pytest.param("--output-dir /proc/x", "--output-dir /proc/x cannot be made in /proc",
                 marks=pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="Linux's /proc")),
    ("--update-cost --report-only", "--report-only: not allowed with argument --update-cost"),
])
def test_bad_input_ends_in_one_sentence_and_runs_nothing(flags, message, tmp_path, capsys):
    (tmp_path / "a-file").write_text("not a folder")
    (tmp_path / "a-folder").mkdir()
    (tmp_path / "a-folder" / "results").write_text("a file where the plots would go")
    (tmp_path / "binary.md").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    os.symlink(tmp_path / "nowhere", tmp_path / "dangling")
    for folder_, name in (("with-a-file", "runs"), ("with-a-lab-file", "lab")):  # files where the
        (tmp_path / folder_).mkdir()  # runs go
        (tmp_path / folder_ / name).write_text("not a folder")
    (tmp_path / "with-a-link").mkdir()
    os.symlink(tmp_path / "nowhere", tmp_path / "with-a-link" / "runs")
    before = snapshot(tmp_path)
    out = tmp_path / "out"
    fill = {"{tmp}": str(tmp_path), "{out}": str(out)}
    for key, value in fill.items():
        flags, message = flags.replace(key, value), message.replace(key, value)
    if "--output-dir" not in flags:
        flags += f" --output-dir {out}"
    with pytest.raises(SystemExit) as stop:
        benchmark.main(flags.split())
    err = capsys.readouterr().err
    assert stop.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert snapshot(tmp_path) == before  # nothing made, nothing run


@pytest.mark.parametrize("field, apart", [("share_covered", "share_covered False against True"),
                                          ("policy_delay", "no policy_delay against 2")])
def test_a_record_of_other_arguments_is_reported_and_its_run_runs_again(field, apart, quick,
                                                                       tmp_path):
    """A record made before a field existed, so without it: another world (the world before the
    option) or an algorithm's default that changed since. It says so and is not restored, so its
    run runs with today's arguments; the other record is restored."""
    out, _, _ = quick
    (tmp_path / "results").mkdir()
    with open(out / "results" / sweep.QUICK_RECORDS) as f:
        records = json.load(f)
    del records["maddpg__n3__s1"]["args"][field]
    with open(tmp_path / "results" / sweep.QUICK_RECORDS, "w") as f:
        json.dump(records, f)
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        sweep.restore_records(benchmark.parse_args(["--quick", "--output-dir", str(tmp_path),
                                                    "--results", str(tmp_path / "RESULTS.md")]),
                              [(row, 3, 1) for row in ROWS])  # the records are of a quick sweep
    assert (f"maddpg__n3__s1 trained with other arguments than its row's today ({apart}): its "
            "run runs again") in stderr.getvalue()
    assert not rows.finished(str(folder(tmp_path, "MADDPG")))
    assert rows.finished(str(folder(tmp_path, "GT on critic and actor")))


def test_a_changed_default_makes_a_new_run_folder_and_leaves_the_old_one(quick, tmp_path,
                                                                          monkeypatch):
    """A run folder is named by what its run trains with: once a default changes (here the quick
    budget's policy delay), the sweep runs the row again in a folder of its own, and yesterday's
    run stays as it was, byte for byte."""
    out, _, _ = quick
    shutil.copytree(out / "runs", tmp_path / "runs")
    before, yesterday = snapshot(tmp_path), folder(tmp_path, "MADDPG")
    monkeypatch.setattr(rows, "QUICK", [*rows.QUICK, "--policy-delay", "1"])
    today = folder(tmp_path, "MADDPG")
    assert today != yesterday and today.name.startswith("maddpg__n3__s1__")
    code, printed = run_sweep(tmp_path, variants=["MADDPG"])
    assert code == 0 and "1 runs: 0 finished before, 1 to run" in printed
    assert rows.finished(str(today)) and rows.finished(str(yesterday))
    assert_kept(before, tmp_path)


def test_a_run_at_scale_is_compared_with_its_run_of_the_plan_and_its_3_uav_run(quick):
    """A run on 6 UAVs is today's only with the Args its command line gives today (MADDPG's 3 / N
    of today's episodes and today's policy delay; a graph row's curriculum) and, for a graph row,
    only when it started from its seed's finished 3-UAV run, not from one that ran again since."""
    out, _, _ = quick
    args = benchmark.parse_args(["--quick", "--output-dir", str(out)])
    today = rows.training_args("MADDPG", tuple(rows.plan_flags(args, "MADDPG", 6)))
    assert sweep.trained_apart(args, today, "MADDPG", 6, 1) == []
    before = {k: v for k, v in today.items() if k != "policy_delay"} | {"buffer_size": 1000}
    assert sweep.trained_apart(args, before, "MADDPG", 6, 1) == [
        f"buffer_size 1000 against {today['buffer_size']}", "no policy_delay against 2"]
    row = "GT on critic and actor"
    three = rows.finished(str(folder(out, row)))
    stage = rows.training_args(row, tuple(rows.plan_flags(args, row, 6)))
    assert stage["policy_delay"] == 1 and stage["max_steps"] == 50
    stage |= {"init_from": os.path.join(three, "model.pt")}
    assert sweep.trained_apart(args, stage, row, 6, 1) == []
    other = os.path.join(os.path.dirname(three), "gt__1__1", "model.pt")
    assert sweep.trained_apart(args, stage | {"init_from": other}, row, 6, 1) == [
        f"init_from {other} against {os.path.join(three, 'model.pt')}"]


def test_a_record_of_the_options_that_left_the_ladder_is_todays_at_their_old_values(quick):
    """A record with or without the options that have since left the ladder for scale/
    (rows.ADDED_SINCE, the world's shared target distances) trained as today's scripts do at their
    old values: it is today's, another value is not, and a run folder's hash leaves them out."""
    out, _, _ = quick
    args = benchmark.parse_args(["--quick", "--output-dir", str(out)])
    row = "GT on critic and actor"
    today = rows.training_args(row, tuple(rows.plan_flags(args, row, 3)))
    old = {"target_slots": 3, "target_tokens": False, "share_target_distances": False}
    assert not old.keys() & today.keys()
    assert sweep.trained_apart(args, today, row, 3, 1) == []
    assert sweep.trained_apart(args, today | old, row, 3, 1) == []
    assert sweep.trained_apart(args, today | old | {"target_slots": 6}, row, 3, 1) == [
        "target_slots 6 against none"]
    assert sweep.trained_apart(args, today | {"share_target_distances": True}, row, 3, 1) == [
        "share_target_distances True against none"]
    assert not old.keys() & rows.defining_args(args, row, 3, 1).keys()


def test_a_corrupted_record_is_reported_and_its_run_runs_again(quick, tmp_path):
    """One bad line of results/runs.json (a merge gone wrong, a truncated copy): the sweep says
    which line, counts that run as not recorded, runs it, and writes the records whole again."""
    out, _, _ = quick
    (tmp_path / "results").mkdir()
    lines = (out / "results" / sweep.QUICK_RECORDS).read_text().splitlines()
    number = next(i for i, line in enumerate(lines, 1) if line.startswith('"maddpg__n3__s1"'))
    lines[number - 1] = lines[number - 1][:200]  # cut short
    (tmp_path / "results" / sweep.QUICK_RECORDS).write_text("\n".join(lines) + "\n")
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        argv = ["--quick", "--seeds", "1", "--workers", "2", "--output-dir", str(tmp_path),
                "--variants", *ROWS, "--results", str(tmp_path / "RESULTS.md")]
        assert benchmark.main(argv) == 0
    assert f"{sweep.QUICK_RECORDS}, line {number}: not a record" in stderr.getvalue()
    assert "2 runs: 1 finished before, 1 to run" in stdout.getvalue()
    assert rows.finished(str(folder(tmp_path, "MADDPG")))
    with open(tmp_path / "results" / sweep.QUICK_RECORDS) as f:
        assert sorted(json.load(f)) == ["gt_on_critic_and_actor__n3__s1", "maddpg__n3__s1"]


def test_a_failed_run_is_reported_and_the_rest_go_on(tmp_path, monkeypatch):
    monkeypatch.setitem(rows.VARIANTS, "Broken", ("maddpg", ["--actor-lr", "1e30", "--critic-lr",
                                                             "1e30"]))
    code, printed = run_sweep(tmp_path, variants=["Broken", "MADDPG"])
    assert code == 1
    assert "failed: Broken, N = 3, seed 1: exit code 2" in printed
    assert rows.finished(str(folder(tmp_path, "MADDPG")))
    log = (folder(tmp_path, "Broken") / "log.txt").read_text()
    assert "training diverged" in log


def test_the_report_holds_both_tables_the_claims_and_the_curves(quick):
    out, _, _ = quick
    text = (out / "RESULTS.md").read_text()
    assert "from 2 of 2 planned runs\n(each with its row's Args of today's scripts" in text
    assert "torch 2.13.0" in text
    assert "| MADDPG | -0.775 | 400 / 1000+ / 1000+ | 0.225 |" in text  # the paper's own row
    short = text.partition("In short")[2].partition("\n\n## ")[0]
    assert short.count("\n| MADDPG | 1 | ") == 1 and "\n| GT on critic and actor | 1 | " in short
    claim = next(line for line in text.splitlines()
                 if line.startswith("| GT on critic and actor earns the most"))
    assert "MADDPG" in claim
    assert claim.rstrip(" |").endswith(("on one seed; not run yet: RMADDPG, Graph, GT on critic, "
                                        "GT on actor"))  # the rows not run are named
    neither_ran = ("| GT on actor earns more than GT on critic | which network has the attention; "
                   "Args: actor_transformer True against False, critic_transformer False against "
                   "True | - | not measured |")
    assert neither_ran in text
    # one of two ran; each claim names what its rows differ in, the Args read off the scripts
    rnn_claim = next(line for line in text.splitlines() if "| RMADDPG earns more than" in line)
    budgets = [rows.script_defaults(s, "buffer_size", "total_episodes")
               for s in ("rmaddpg", "maddpg")]
    apart = ("| a GRU in the actor; Args: buffer_size {:,} against {:,}, total_episodes {:,} "
             "against {:,} |").format(*[b[k] for k in ("buffer_size", "total_episodes")
                                        for b in budgets])
    assert apart in rnn_claim  # only what differs is named, read off the scripts
    assert "| return per agent: MADDPG " in rnn_claim
    assert ("| Attention earns more than graph convolution | attention against graph filters in "
            "both networks; Args: actor_transformer True against False, critic_transformer True "
            "against False |") in text
    fewest_steps = next(line for line in text.splitlines() if "fewest steps, N = 3" in line)
    # 20 quick steps: a tie
    assert fewest_steps.endswith("| not decided: no episode of any row reached the goal |")
    for name in report.FIGURES:
        assert f"](results/{name})" in text and (out / "results" / name).is_file()


def test_the_controlled_rows_are_one_setting_of_the_transformer_script_apart():
    """What the claims table says two rows differ in is read off the scripts and their flags, so
    a default moved in a script shows there."""
    apart = rows.args_apart
    full = "GT on critic and actor"
    assert apart(full, "GT script, no RNN") == "rnn True against False"
    assert apart(full, "GT on critic") == "actor_transformer True against False"
    assert apart(full, "GT script, graph filters") == ("actor_transformer True against False, "
                                                       "critic_transformer True against False")
    # Graph against MADDPG is more than its graph filters: the table says so
    assert "critic_lr 0.01 against 0.001" in apart("MADDPG", "Graph")
    assert "hidden_dim 64 against 16" in apart("MADDPG", "Graph")


def test_a_rewritten_report_keeps_its_hand_written_reading_and_runs_nothing(quick, tmp_path):
    out, _, _ = quick
    path = tmp_path / "RESULTS.md"
    path.write_text(f"old numbers\n{report.READING_MARK}\n## Reading\n\nWritten by hand.\n")
    code, _ = run_sweep(out, "--report-only", "--results", str(path),
                        variants=["MADDPG", "RMADDPG"])
    text = path.read_text()
    assert code == 0 and "old numbers" not in text
    assert text.endswith("## Reading\n\nWritten by hand.\n")
    assert "from 1 of 2 planned runs" in text and not (folder(out, "RMADDPG")).exists()


@pytest.mark.parametrize("case", ["args.json edited", "a link to another row's run"])
def test_a_folder_that_holds_another_run_than_its_name_says_is_said_and_left(case, quick,
                                                                               tmp_path):
    """A run folder is not trusted by its name: an args.json edited after the run (gamma), or a
    link from MADDPG's folder to the transformer's run, is said in one line, is in no table, and
    the sweep neither counts it nor writes into it."""
    shutil.copytree(quick[0] / "runs", tmp_path / "runs")
    maddpg = folder(tmp_path, "MADDPG")
    if case == "args.json edited":
        args_json = next(maddpg.glob("*/args.json"))
        args_json.write_text(args_json.read_text().replace('"gamma": 0.95', '"gamma": 0.5'))
    else:
        shutil.rmtree(maddpg)
        os.symlink(folder(tmp_path, "GT on critic and actor"), maddpg)
    before = snapshot(tmp_path)
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()) as out:
        argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path), "--variants", "MADDPG"]
        assert benchmark.main([*argv, "--report-only"]) == 0
        assert "| MADDPG | - |" in out.getvalue()
        assert benchmark.main([*argv, "--workers", "1"]) == 1  # the run: not run, a failure
    assert_kept(before, tmp_path, ["table.md", "curves_"])
    said = [line for line in stderr.getvalue().splitlines() if "its args.json is not of" in line
            or "its args.json is of" in line]
    assert len(said) == 1 and said[0].endswith("it is not counted, and left as it is"), said
    assert "MADDPG, N = 3, seed 1: not run: " in out.getvalue()


@pytest.mark.parametrize(
    "better, others, higher_is_better, expected",
    [([3.0, 3.2], [[1.0, 1.2]], True, "holds"),
     ([1.0, 3.0], [[1.5, 1.7]], True, "holds, within the seeds' spread"),
     ([1.0, 1.2], [[3.0, 3.2], [0.0, 0.1]], True, "does not hold"),
     ([1.0, 1.2], [[3.0, 3.2]], False, "holds"),
     ([2.0, 2.2], [[2.1, 2.3]], False, "holds, within the seeds' spread"),
     ([2.1, 2.3], [[2.0, 2.2]], False, "does not hold, within the seeds' spread"),
     ([2.3], [[2.0, 2.2]], True, "holds, on one seed")],
)
def test_a_claims_verdict_reads_the_means_and_the_spread(
    better, others, higher_is_better, expected
):
    assert claims.verdict(better, others, higher_is_better) == expected


def test_the_step_claims_weigh_the_full_method_against_every_row_of_the_papers_table():
    """The paper's Table 1 has the full method fastest of all its rows at 3, 6 and 9 agents: a
    claim at scale read against MADDPG and RMADDPG alone, which fail there, could only hold."""
    step_claims = [c for c in claims.CLAIMS if c[1].startswith("steps at")]
    assert [metric for _, metric, *_ in step_claims] == ["steps at 3", "steps at 6", "steps at 9"]
    for _, _, better, worse, _ in step_claims:
        assert better == "GT on critic and actor" and better not in worse
        assert {better, *worse} == set(report.PAPER_TABLE_1)  # the paper's six rows, all of them


def test_update_cost_reads_a_round_and_acting_off_the_scripts_own_log(tmp_path):
    """MADDPG at N = 3: a round (1024 samples, three critics and actors) costs more than the 100
    env steps of acting between two rounds, as every script here is bound by its updates."""
    ms_per_round, acting_steps_per_s = cost.update_cost("maddpg", [], 3, str(tmp_path), acting=4,
                                                        updates=2)
    assert acting_steps_per_s > 1000 and ms_per_round > 1000 * 100 / acting_steps_per_s


def test_the_slurm_array_job_runs_a_task_each_and_the_report_collects_them(tmp_path):
    code, script = run_sweep(tmp_path, "--print-sbatch", variants=["MADDPG"])
    path = tmp_path / "sweep.sbatch"
    path.write_text(script)
    assert code == 0 and "#SBATCH --array=0-0" in script and not (tmp_path / "runs").exists()
    env = {**os.environ, "SLURM_ARRAY_TASK_ID": "0", "SLURM_SUBMIT_DIR": str(ROOT)}
    assert subprocess.run(["bash", str(path)], env=env, capture_output=True).returncode == 0
    assert rows.finished(str(folder(tmp_path, "MADDPG")))
    env["SLURM_ARRAY_TASK_ID"] = "1"  # no such run: one sentence and exit code 2
    assert subprocess.run(["bash", str(path)], env=env, capture_output=True).returncode == 2
    code, printed = run_sweep(tmp_path, "--report-only", variants=["MADDPG"])
    assert code == 0 and "| MADDPG |" in printed


def test_memory_probe_measures_what_velocity_alone_can_carry():
    """With targets in every observation a memoryless policy is the oracle; reported once in 100
    steps, coasting or holding its velocity covers no episode's targets while the oracle (every
    target seen) covers every one, and speed as memory lies between on score."""
    text = memory.probe_table(episodes=8, report_every=(1, 100))
    cells = {line.split(" | ")[0][2:]: [c.split(" / ") for c in line.strip(" |").split(" | ")[1:]]
             for line in text.splitlines()[2:]}
    (oracle, coast, hold, speed), (oracle_100, coast_100, hold_100, speed_100) = cells.values()
    assert list(cells) == ["k = 1", "k = 100"]
    assert oracle == coast == hold == ["1.00", "1.000"] and speed[0] == "1.00"
    assert oracle_100 == ["1.00", "1.000"] and coast_100[0] == hold_100[0] == "0.00"
    assert float(hold_100[1]) < float(coast_100[1]) < float(speed_100[1]) < 1.0


def test_memory_probe_is_a_flag(capsys, monkeypatch):
    probe = memory.probe_table
    monkeypatch.setattr(memory, "probe_table", lambda: probe(episodes=2, report_every=(10,)))
    assert benchmark.main(["--memory-probe"]) == 0
    assert "| k = 10 |" in capsys.readouterr().out


def test_the_greedy_planner_takes_the_cheapest_pair_first_and_never_revises():
    """Two UAVs, two targets: greedy takes the 1.0 pair, leaving 10 (total 11) where the matching
    pays 2 + 2; on random costs it is a permutation never cheaper than the optimal matching."""
    dist = np.array([[[1.0, 2.0], [2.0, 10.0]]])
    assert planners.greedy_matching(dist).tolist() == [[0, 1]]
    assert env_wargame.min_cost_matching(dist).tolist() == [[1, 0]]
    costs = np.random.default_rng(0).uniform(size=(50, 5, 5))
    greedy, best = planners.greedy_matching(costs), env_wargame.min_cost_matching(costs)
    assert (np.sort(greedy, axis=1) == np.arange(5)).all()
    greedy_total, best_total = (np.take_along_axis(costs, m[..., None], axis=2).sum(axis=(1, 2))
                                for m in (greedy, best))
    assert (greedy_total >= best_total - 1e-12).all() and (greedy_total > best_total).any()


def test_the_local_rule_heads_for_the_nearest_target_no_teammate_is_nearer_to():
    """UAV 0 is nearest to both targets: it takes its nearer one; UAV 1, nearest to none, its own
    nearest, which is UAV 0's (the deadlock the rule is known for)."""
    dist = np.array([[[1.0, 2.0], [1.5, 3.0]]])  # [E, uav, target]
    assert planners.nearest_unclaimed(dist).tolist() == [[0, 0]]
    dist = np.array([[[1.0, 2.0], [3.0, 1.5]]])  # each UAV nearest to one target
    assert planners.nearest_unclaimed(dist).tolist() == [[0, 1]]


def test_the_planner_probe_orders_the_planners_as_planning_does(capsys, monkeypatch):
    """On 6 UAVs the optimal matching is fastest and always succeeds, the greedy planner slower,
    the local rule fails most episodes; the flag prints the table."""
    text = planners.planner_table(num_agents=(6,), episodes=20)
    cells = [line.strip(" |").split(" | ")[1] for line in text.splitlines()[2:]]
    optimal, greedy, local = cells
    assert "success" not in optimal and float(optimal) < float(greedy.split(",")[0])
    assert float(local.split("success ")[1]) < 0.5
    probe = planners.planner_table
    monkeypatch.setattr(planners, "planner_table", lambda: probe(num_agents=(3,), episodes=2))
    assert benchmark.main(["--planner-probe"]) == 0
    assert "| a central planner matching greedily |" in capsys.readouterr().out


def test_the_memory_rows_train_on_3_uavs_only_where_memory_matters(tmp_path):
    """The paper's two RNN claims again on the memory world: 3 UAVs only, targets every 25 steps,
    each pair as far apart in Args as on the default world."""
    assert {n for _, n, _ in rows.plan(list(rows.MEMORY_ROWS), [1], [3, 6, 9])} == {3}
    args = benchmark.parse_args(["--output-dir", str(tmp_path)])
    for row in rows.MEMORY_ROWS:
        line = rows.command(args, row, 3, 1)
        assert line[line.index("--target-report-every") + 1] == "25"
        assert rows.training_args(row)["target_report_every"] == 25
    for without, with_memory in rows.MEMORY_PAIRS:
        assert rows.args_apart(without + ", memory world", with_memory + ", memory world") == (
            rows.args_apart(without, with_memory))


def test_the_memory_table_reads_each_pair_on_both_worlds(quick):
    out, _, _ = quick
    args = benchmark.parse_args(["--quick", "--output-dir", str(out)])
    table = tables.memory_table(args, [1])
    lines = {line.split(" | ")[0]: line for line in table.splitlines()[2:]}
    assert len(lines) == 2 * len(rows.MEMORY_PAIRS)
    maddpg = lines["| the default: MADDPG against RMADDPG"].split(" | ")
    assert maddpg[1].endswith("(1)") and maddpg[2] == "- |"  # only MADDPG ran in the quick sweep
    assert "`--target-report-every 25`: MADDPG against RMADDPG" in table
    assert "## When memory matters" in (out / "RESULTS.md").read_text() and table in (
        out / "RESULTS.md").read_text()


def test_the_report_shows_an_episode_of_the_memory_world(tmp_path):
    code, _ = run_sweep(tmp_path, "--results", str(tmp_path / "RESULTS.md"),
                        variants=[report.MEMORY_EPISODE])
    assert code == 0 and (tmp_path / "results" / "memory_episode.png").exists()
    assert "(results/memory_episode.png)" in (tmp_path / "RESULTS.md").read_text()
    # a fresh clone has the records and the picture, not the run's folder: the report keeps it
    fresh = tmp_path / "fresh"
    shutil.copytree(tmp_path / "results", fresh / "results")
    run_sweep(fresh, "--results", str(fresh / "RESULTS.md"), "--report-only",
              variants=[report.MEMORY_EPISODE])
    assert "(results/memory_episode.png)" in (fresh / "RESULTS.md").read_text()


def test_a_run_left_to_another_sweep_is_no_failure(quick):
    """A second sweep on the same plan meets runs the first has finished or is running: each is
    skipped, none is counted as failed."""
    out, _, _ = quick
    args = benchmark.parse_args(["--quick", "--output-dir", str(out)])
    assert sweep.in_parallel(args, sweep.run, [(row, 3, 1) for row in ROWS], "again") == []


def test_a_relative_output_dir_is_read_against_the_working_folder(tmp_path, monkeypatch):
    """From a folder other than the repository, --output-dir relbench holds the runs, their logs
    and the table, and the table reads them."""
    monkeypatch.chdir(tmp_path)
    code, printed = run_sweep("relbench", variants=["MADDPG"])
    assert code == 0 and rows.finished(str(folder(tmp_path / "relbench", "MADDPG")))
    assert (tmp_path / "relbench" / "table.md").is_file()
    assert not (ROOT / "relbench").exists()
    line = next(line for line in printed.splitlines() if line.startswith("| MADDPG |"))
    assert line.split(" | ")[2] != "-"  # the score cell was read


@pytest.mark.parametrize("contents, message", [
    (b"\x89PNG\r\n\x1a\n\xff\xfe random bytes", "cannot be read as the records"),
    (b"[1, 2, 3]", "holds a JSON list, not records by run name")])
def test_a_records_file_that_holds_no_records_stops_the_sweep_untouched(contents, message,
                                                                        tmp_path, capsys):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / sweep.QUICK_RECORDS).write_bytes(contents)
    argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path / "out"), "--variants",
            "MADDPG", "--results", str(tmp_path / "RESULTS.md")]
    with pytest.raises(SystemExit) as stop:
        benchmark.main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert (tmp_path / "results" / sweep.QUICK_RECORDS).read_bytes() == contents
    assert sorted(os.listdir(tmp_path)) == ["results"]


@pytest.mark.parametrize("field, value, message", [
    ("finished_at", "yesterday", "has a finished_at that is not a time"),
    ("folder", "/tmp/elsewhere", "names a folder that is not a plain name"),
    ("folder", "..", "names a folder that is not a plain name"),
    ("progress", "rows", "has progress rows that are not lists")])
def test_a_record_of_the_wrong_shape_is_said_and_the_rest_are_kept(field, value, message, quick,
                                                                   tmp_path):
    out, _, _ = quick
    (tmp_path / "results").mkdir()
    with open(out / "results" / sweep.QUICK_RECORDS) as f:
        records = json.load(f)
    records["maddpg__n3__s1"][field] = value
    with open(tmp_path / "results" / sweep.QUICK_RECORDS, "w") as f:
        json.dump(records, f)
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        sweep.restore_records(benchmark.parse_args(["--quick", "--output-dir",
                                                    str(tmp_path / "out"), "--results",
                                                    str(tmp_path / "RESULTS.md")]),
                              [(row, 3, 1) for row in ROWS])
    assert f"the record of maddpg__n3__s1 {message}" in stderr.getvalue()
    assert not rows.finished(str(folder(tmp_path / "out", "MADDPG")))
    assert rows.finished(str(folder(tmp_path / "out", "GT on critic and actor")))
    assert sorted(os.listdir(tmp_path)) == ["out", "results"]  # nothing written outside


@pytest.mark.parametrize("damage, message", [
    ("eval.json", "cannot read its files (JSONDecodeError)"), ("{}", "its eval.json lacks a field"),
    ("progress.csv", "no progress.csv")])
def test_a_run_folder_that_cannot_be_read_counts_as_not_finished(damage, message, quick, tmp_path,
                                                                 capsys):
    out, _, _ = quick
    shutil.copytree(out / "runs", tmp_path / "runs")
    run_dir = rows.finished(str(folder(tmp_path, "MADDPG")))
    if damage == "progress.csv":
        os.remove(os.path.join(run_dir, "progress.csv"))
    else:
        with open(os.path.join(run_dir, "eval.json"), "w") as f:
            f.write('{"num_agents": 3, "team_re' if damage == "eval.json" else damage)
    argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path), "--variants", *ROWS,
            "--report-only"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert benchmark.main(argv) == 0
    err = capsys.readouterr().err
    assert f"{run_dir}: {message}" in err and "it counts as not finished and runs again" in err
    assert err.count(run_dir) == 1  # said once


def set_first(rows_or_eval, path, value):
    """Set the field at `path` (keys and indices) of a parsed eval.json or progress rows."""
    *parents, last = path
    for key in parents:
        rows_or_eval = rows_or_eval[key]
    rows_or_eval[last] = value


@pytest.mark.parametrize("path, value, message", [
    (("normalized_score",), "abc",
     "its eval.json has 'abc' for normalized_score, not a number"),
    (("normalized_score",), None, "None for normalized_score, not a number"),
    (("steps_to_goal_mean",), "fast", "'fast' for steps_to_goal_mean"),
    (("return_per_agent", 1), "x", "'x' for return_per_agent, not a number"),
    (("by_num_agents", "6"), {"success_rate": "high", "normalized_score": 0.5, "team_return": 1},
     "its eval.json at N = 6 has 'high' for success_rate, not a number"),
    (("progress", 0, "team_return"), "abc", "its progress.csv has 'abc' for team_return"),
])
def test_a_run_folder_of_the_wrong_types_is_said_once_and_counts_as_not_finished(
        path, value, message, quick, tmp_path, capsys):
    out, _, _ = quick
    shutil.copytree(out / "runs", tmp_path / "runs")
    run_dir = rows.finished(str(folder(tmp_path, "MADDPG")))
    if path[0] == "progress":
        progress = tables.read_progress(run_dir)
        set_first(progress, path[1:], value)
        with open(os.path.join(run_dir, "progress.csv"), "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(progress[0]))
            writer.writeheader()
            writer.writerows(progress)
    else:
        evaluation = sweep.read_json(os.path.join(run_dir, "eval.json"))
        set_first(evaluation, path, value)
        with open(os.path.join(run_dir, "eval.json"), "w") as f:
            json.dump(evaluation, f)
    argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path), "--variants", *ROWS,
            "--report-only"]
    with contextlib.redirect_stdout(io.StringIO()) as stdout:
        assert benchmark.main(argv) == 0
    err = capsys.readouterr().err
    assert f"{run_dir}: its " in err and message in err and "counts as not finished" in err, err
    assert err.count(run_dir) == 1 and "Traceback" not in err
    assert "| MADDPG | - |" in stdout.getvalue()  # the row has no finished run


def test_a_record_of_the_wrong_types_is_restored_said_and_not_reported(quick, tmp_path, capsys):
    """A NaN that a record stored as null, and a progress row of words: the run counts as not
    finished, the other row is reported."""
    out, _, _ = quick
    (tmp_path / "results").mkdir()
    with open(out / "results" / sweep.QUICK_RECORDS) as f:
        records = json.load(f)
    records["maddpg__n3__s1"]["eval"]["normalized_score"] = None
    records["gt_on_critic_and_actor__n3__s1"]["progress"][0][0] = "abc"
    with open(tmp_path / "results" / sweep.QUICK_RECORDS, "w") as f:
        json.dump(records, f)
    argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path / "out"), "--variants", *ROWS,
            "--report-only", "--results", str(tmp_path / "RESULTS.md")]
    with contextlib.redirect_stdout(io.StringIO()):
        assert benchmark.main(argv) == 0
    err = capsys.readouterr().err
    assert "None for normalized_score, not a number" in err, err
    assert "its progress.csv has 'abc' for episode, not a number" in err, err
    assert "Traceback" not in err


def test_a_curve_flattens_where_it_has_made_95_percent_of_its_rise():
    """A return that climbs from 0 to 100 over the first 1,000 of 2,000 episodes, then holds with
    noise: it flattens near episode 1,000 (the smoothing lags by half its window), from all its
    rows as from the records' thinned ones."""
    episodes = np.arange(16, 2001, 16)
    noise = np.random.default_rng(0).normal(0.0, 3.0, episodes.size)
    rows_of_run = [{"episode": str(e), "team_return": str(min(e, 1000) / 10 + n)}
                   for e, n in zip(episodes, noise)]
    assert 950 <= tables.flattens_by(rows_of_run) <= 1060
    assert 950 <= tables.flattens_by(rows_of_run[::5] + rows_of_run[-1:]) <= 1100


def test_a_run_and_its_record_flatten_at_the_same_episode_and_plot_the_same():
    """The records keep a long curve binned (a stretch's mean return at its last episode), and
    flattens_by and the plots read every curve binned: RESULTS.md's "curve flattens by" and its
    curves regenerated on a fresh clone are the ones made on the machine that ran it. Thinned
    rows, as the records kept them before, moved it by thousands of episodes on the sweep's
    runs."""
    episodes = np.arange(16, 90_001, 16)  # a default run's rows
    noise = np.random.default_rng(1).normal(0.0, 20.0, episodes.size)
    rows_of_run = [{"episode": str(e), "team_return": f"{min(e, 50_000) / 500 + n:.4f}",
                    "wall_time": f"{e / 100:.2f}", "sps": "1000"} for e, n in zip(episodes, noise)]
    recorded = sweep.binned(rows_of_run)
    assert len(recorded) == sweep.RECORDED_ROWS and recorded[-1] == {
        **rows_of_run[-1], "team_return": recorded[-1]["team_return"]}  # ends where the run did
    assert tables.flattens_by(recorded) == tables.flattens_by(rows_of_run)
    assert sweep.binned(recorded) == recorded
    for drawn_here, drawn_elsewhere in zip(report.training_curve(rows_of_run),
                                           report.training_curve(recorded)):
        assert np.array_equal(drawn_here, drawn_elsewhere) and drawn_here.size == len(recorded)


# ---------------------------------------------------------------------- the sweep never destroys
def snapshot(root):
    """Every file, folder and link under root: {path from root: the file's bytes, "folder", or
    ("link", its target)}; a linked folder is not walked into."""
    found = {}
    for parent, folders, files in os.walk(root):
        for name in folders + files:
            path = os.path.join(parent, name)
            key = os.path.relpath(path, root)
            if os.path.islink(path):
                found[key] = ("link", os.readlink(path))
            elif name in folders:
                found[key] = "folder"
            else:
                with open(path, "rb") as f:
                    found[key] = f.read()
    return found


def assert_kept(before, root, written=()):
    """Every file, folder and link of the snapshot `before` is under root as it was, but for the
    paths that start with one of `written` (what the command was asked to write)."""
    now = snapshot(root)
    changed = [key for key, value in before.items()
               if now.get(key) != value and not key.startswith(tuple(written))]
    assert not changed, changed


def a_dead_pid():
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True)
    return gone.stdout.strip()


def of_seed(run_folder, seed):
    """A copy of a finished run made the run of another seed, as its args.json says."""
    args_json, = run_folder.glob("*/args.json")
    args_json.write_text(json.dumps(json.loads(args_json.read_text()) | {"seed": seed}))


def every_kind_of_run_folder(quick, tree):
    """A tree of MADDPG's quick runs, seeds 1-6, with one of each kind of folder a sweep meets,
    in tree / "out", the records beside tree / "RESULTS.md"; returns the seeds' folders."""
    out, _, _ = quick
    (tree / "results").mkdir(parents=True)
    shutil.copy(out / "results" / sweep.QUICK_RECORDS, tree / "results")
    done = folder(out, "MADDPG")
    seeds = {seed: folder(tree / "out", "MADDPG", seed=seed) for seed in range(1, 7)}
    args = benchmark.parse_args(["--quick", "--output-dir", str(tree / "out"), "--results",
                                 str(tree / "RESULTS.md")])
    sweep.restore_records(args, [("MADDPG", 3, 1)])  # seed 1: restored, as on a fresh clone
    interrupted = seeds[2] / "maddpg__2__1700000000"  # seed 2: a model.pt, no evaluation
    shutil.copytree(rows.finished(str(done)), interrupted)
    os.remove(interrupted / "eval.json")
    shutil.copytree(done, tree / "elsewhere")  # seed 3: a link to a finished run
    of_seed(tree / "elsewhere", 3)
    os.symlink(tree / "elsewhere", seeds[3])
    for seed, pid in ((4, os.getpid()), (5, a_dead_pid())):  # a live and a dead marker
        seeds[seed].mkdir()
        (seeds[seed] / sweep.RUNNING).write_text(f"{platform.node()} {pid}\n")
    shutil.copytree(done, seeds[6])  # seed 6: finished here
    of_seed(seeds[6], 6)
    runs = tree / "out" / "runs"
    shutil.copytree(done, runs / "maddpg__n3__s1")  # yesterday's layout, and yesterday's Args
    shutil.copytree(done, runs / "maddpg__n3__s1__0badc0de")
    (runs / "my-notes").mkdir()
    (runs / "my-notes" / "notes.txt").write_text("a folder the user made\n")
    os.symlink(tree / "nowhere", runs / "dangling")
    (tree / "out" / "notes.txt").write_text("mine\n")
    a_lab = tree / "out" / "lab"  # the lab's: finished, interrupted (model.pt), cut short
    shutil.copytree(done, a_lab / "maddpg__s1")
    shutil.copytree(interrupted, a_lab / "maddpg__s2" / interrupted.name)
    shutil.copytree(done, a_lab / "maddpg__s3")
    with open(next((a_lab / "maddpg__s3").glob("*/eval.json")), "r+") as f:
        f.truncate(50)
    (a_lab / "cpu_seconds.json").write_text('{"maddpg__s1": 1.5}')
    return seeds


def test_every_mode_keeps_every_file_it_did_not_write(quick, tmp_path, monkeypatch):
    """The sweep creates and never destroys: each mode, on a tree of every kind of run folder
    (finished, restored, interrupted with its model.pt, linked, running in another sweep, left by
    a killed one, of other Args, of the quick budget under the default one, the user's own) and a
    lab's (finished, interrupted, cut short), leaves every file there as it was, but for the
    table, the results and the lab's records it is asked to write; the repository's results/
    stay as they are."""
    tree = tmp_path / "tree"
    seeds = every_kind_of_run_folder(quick, tree)
    plan = ["--variants", "MADDPG", "--seeds", *map(str, seeds), "--output-dir",
            str(tree / "out")]
    results = ["--results", str(tree / "RESULTS.md")]
    written = ("RESULTS.md", "results", os.path.join("out", "table.md"),
               os.path.join("out", "curves_"), os.path.join("out", "lab.json"),
               os.path.join("out", "lab", "cpu_seconds.json"),
               os.path.join("out", "attention_episode.png"))
    monkeypatch.chdir(tree)  # the probes take no folder: whatever they wrote would be here
    tiny_lab(monkeypatch, exercises=("maddpg",), seeds=(1, 2, 3))
    repository = snapshot(ROOT / "results")
    for mode in (["--quick", "--print-commands", *plan, *results], ["--print-commands", *plan],
                 ["--quick", "--print-sbatch", *plan, *results], ["--print-sbatch", *plan],
                 ["--quick", "--report-only", *plan, *results], ["--report-only", *plan, *results],
                 ["--memory-probe"], ["--lab", "--output-dir", str(tree / "out")],
                 ["--attention-picture", "--output-dir", str(tree / "out")],
                 ["--quick", "--workers", "2", *plan, *results]):
        before = snapshot(tree)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            assert benchmark.main(mode) == 0, mode
        assert_kept(before, tree, written)
    assert snapshot(ROOT / "results") == repository  # the committed records, lab.json among them
    for seed in (2, 3):  # the lab ran its interrupted and cut runs again, beside their old files
        assert rows.finished(str(tree / "out" / "lab" / f"maddpg__s{seed}"))
    # the sweep ran the interrupted run and the one a killed sweep left, beside their old files
    assert rows.finished(str(seeds[2])) and rows.finished(str(seeds[5]))
    assert not rows.finished(str(seeds[4]))  # left to the live sweep


def test_an_interrupted_run_beside_its_record_is_kept_and_printed(quick, tmp_path):
    """A graph row's 3-UAV run stopped with its model.pt, beside a record of that run: printing
    the commands of the row on 3 and 6 UAVs deletes nothing (the record is not restored over the
    folder that exists) and prints the 3-UAV run; the same through a link to that folder."""
    out, _, _ = quick
    row = "GT on critic and actor"
    for name, linked in (("plain", False), ("linked", True)):
        tree = tmp_path / name
        (tree / "results").mkdir(parents=True)
        shutil.copy(out / "results" / sweep.QUICK_RECORDS, tree / "results")
        interrupted = tree / "copy" / f"{rows.slug(row)}__1__1700000000"
        shutil.copytree(rows.finished(str(folder(out, row))), interrupted)
        os.remove(interrupted / "eval.json")
        three = folder(tree / "out", row)
        three.parent.mkdir(parents=True)
        if linked:
            os.symlink(tree / "copy", three)
        else:
            shutil.copytree(tree / "copy", three)
        before = snapshot(tree)
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            argv = ["--quick", "--variants", row, "--seeds", "1", "--num-agents", "3", "6",
                    "--output-dir", str(tree / "out"), "--results", str(tree / "RESULTS.md"),
                    "--print-commands"]
            assert benchmark.main(argv) == 0
        assert_kept(before, tree, ["results"])
        printed = [shlex.split(line) for line in stdout.getvalue().splitlines()]
        assert [value_of(argv, "--num-agents") for argv in printed] == ["3"]
        assert "1 runs start from 3-UAV runs that have not finished" in stderr.getvalue()


def test_report_only_never_writes_into_a_run_folder(quick, tmp_path):
    """A run folder whose eval.json was cut short, beside a record of that run: --report-only
    says the run is not finished and leaves its folder as it is (the record is restored only where
    no folder is)."""
    out, _, _ = quick
    shutil.copytree(out / "runs", tmp_path / "runs")
    (tmp_path / "results").mkdir()
    shutil.copy(out / "results" / sweep.QUICK_RECORDS, tmp_path / "results")
    evaluation = os.path.join(rows.finished(str(folder(tmp_path, "MADDPG"))), "eval.json")
    with open(evaluation, "r+") as f:
        f.truncate(100)
    before = snapshot(tmp_path)
    code, printed = run_sweep(tmp_path, "--report-only", "--results", str(tmp_path / "R.md"),
                              variants=["MADDPG"])
    assert code == 0 and "| MADDPG | - |" in printed
    assert_kept(before, tmp_path, ["R.md", "results", "table.md", "curves_"])
    assert not rows.finished(str(folder(tmp_path, "MADDPG")))


def test_printing_the_default_budgets_commands_leaves_the_quick_runs_and_the_live_ones(quick,
                                                                                      tmp_path):
    """Without --quick, a finished quick run is another run (its folder's name says so): it stays,
    and the default run's command is printed. A run alive in another sweep is not printed."""
    out, _, _ = quick
    shutil.copytree(out / "runs", tmp_path / "runs")
    live = folder(tmp_path, "RMADDPG", budget=())
    live.mkdir()
    (live / sweep.RUNNING).write_text(f"{platform.node()} {os.getpid()}\n")
    before = snapshot(tmp_path)
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        argv = ["--seeds", "1", "--output-dir", str(tmp_path), "--variants", "MADDPG", "RMADDPG"]
        assert benchmark.main([*argv, "--print-commands"]) == 0
    assert_kept(before, tmp_path)
    printed = [shlex.split(line) for line in stdout.getvalue().splitlines()]
    assert [argv[1] for argv in printed] == ["maddpg.py"] and "--quick" not in printed[0]
    assert "1 runs running in another sweep: not printed" in stderr.getvalue()


def test_report_only_without_quick_does_not_report_a_quick_run(quick):
    """The default rows' table reads the default budget's runs only: a quick run is no row's."""
    out, _, _ = quick
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        argv = ["--seeds", "1", "--output-dir", str(out), "--variants", *ROWS, "--report-only"]
        assert benchmark.main(argv) == 0
    assert "| MADDPG | - |" in stdout.getvalue()


@pytest.mark.parametrize("who, stop", [("group", signal.SIGINT), ("sweep", signal.SIGTERM)])
def test_a_signal_stops_the_sweep_in_one_sentence_and_starts_no_other_run(who, stop, tmp_path):
    """Ctrl-C (to the whole process group, as a terminal sends it) or SIGTERM to the sweep alone,
    while its first run trains: that run stops (the sweep passes the signal on), no other run
    starts, and the sweep ends in one sentence with exit status 130."""
    out = tmp_path / "c"
    process = subprocess.Popen(
        [sys.executable, "benchmark.py", "--variants", "MADDPG", "RMADDPG", "Graph", "--seeds",
         "1", "--quick", "--workers", "1", "--output-dir", str(out)], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    for _ in range(600):  # until the first run's marker names its process
        markers = list((out / "runs").glob(f"maddpg__*/{sweep.RUNNING}"))
        if markers and markers[0].read_text().strip():
            break
        time.sleep(0.1)
    (os.killpg if who == "group" else os.kill)(process.pid, stop)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 130 and "Traceback" not in stderr, stderr
    assert stderr.strip().splitlines()[-1].startswith(
        f"benchmark.py: stopped by {stop.name}: the runs under way")
    assert [p.name.split("__")[0] for p in (out / "runs").iterdir()] == ["maddpg"]
    assert not list((out / "runs").glob(f"*/{sweep.RUNNING}"))  # its own marker is gone


BAD_ARGS_JSON = [
    (None, "no args.json"), ('{"seed": 1, "total_ep', "cannot read its files (JSONDecodeError)"),
    ("[1, 2]", "its args.json holds a JSON list, not a run's Args")]
"""an args.json missing, cut short or not an object, and what the sweep says of it"""


@pytest.mark.parametrize("damage, message, mode", [
    *[(*bad, mode) for bad in BAD_ARGS_JSON for mode in (["--print-commands"], ["--report-only"])],
    (*BAD_ARGS_JSON[-1], [])])  # the sweep trains the run again: once is enough
def test_a_run_folder_with_a_bad_args_json_counts_as_not_finished(damage, message, mode, quick,
                                                                  tmp_path, capsys):
    """Missing, cut short or not an object: one line, and the run counts as not finished, in
    every mode that reads run folders."""
    out, _, _ = quick
    shutil.copytree(out / "runs", tmp_path / "runs")
    run_dir = rows.finished(str(folder(tmp_path, "MADDPG")))
    os.remove(os.path.join(run_dir, "args.json"))
    if damage:
        with open(os.path.join(run_dir, "args.json"), "w") as f:
            f.write(damage)
    mode = mode or ["--workers", "2"]  # the sweep runs it again, beside the damaged one
    argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path), "--variants", "MADDPG"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert benchmark.main([*argv, *mode]) == 0
    err = capsys.readouterr().err
    assert f"{run_dir}: {message}: it counts as not finished" in err and "Traceback" not in err
    assert err.count(run_dir) == 1


def test_a_marker_of_another_shape_counts_as_unreadable(tmp_path):
    """A 20-digit PID, or a folder where a marker would be: no run is alive there."""
    (tmp_path / sweep.RUNNING).write_text(f"{platform.node()} {'9' * 20}\n")
    (tmp_path / "running-2.pid").mkdir()
    assert not sweep.running_elsewhere(str(tmp_path))


def test_a_folder_named_like_the_marker_does_not_stop_the_run(tmp_path):
    """The run's own marker goes beside it (running-2.pid), and is gone when the run is."""
    run = folder(tmp_path, "MADDPG")
    (run / sweep.RUNNING).mkdir(parents=True)
    code, printed = run_sweep(tmp_path, variants=["MADDPG"])
    assert code == 0 and rows.finished(str(run))
    assert sorted(p.name for p in run.iterdir() if not p.name.startswith("maddpg__")) == [
        "log.txt", sweep.RUNNING]


def test_a_record_finished_at_no_time_is_said_and_not_restored(quick, tmp_path, capsys):
    """A finished_at past what a file's time can hold: one line, no folder, partial or whole."""
    out, _, _ = quick
    (tmp_path / "results").mkdir()
    with open(out / "results" / sweep.QUICK_RECORDS) as f:
        records = json.load(f)
    records["maddpg__n3__s1"]["finished_at"] = 1e300
    (tmp_path / "results" / sweep.QUICK_RECORDS).write_text(json.dumps(records))
    args = benchmark.parse_args(["--quick", "--output-dir", str(tmp_path / "out"), "--results",
                                 str(tmp_path / "RESULTS.md")])
    sweep.restore_records(args, [("MADDPG", 3, 1)])
    assert "has a finished_at that is not a time from 1970 to 2100" in capsys.readouterr().err
    assert not (tmp_path / "out" / "runs").exists() or not list((tmp_path / "out" / "runs")
                                                                 .iterdir())


def test_the_slurm_jobs_collect_line_reports_whatever_the_print_flag_was_typed_as(tmp_path):
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        argv = ["--quick", "--seeds", "1", "--output-dir", str(tmp_path), "--variants", "MADDPG"]
        assert benchmark.main([*argv, "--print-sb"]) == 0
    collect = next(line for line in stdout.getvalue().splitlines() if "--report-only" in line)
    assert "--print-s" not in collect and collect.endswith("--report-only")


def test_the_lab_trains_each_change_in_a_copy_and_resumes(tmp_path, monkeypatch, capsys):
    """benchmark.py --lab, at TINY's budget, two exercises on two seeds: the changed script runs
    from a scratch copy (the repository's file stays as it was) and scores otherwise than the
    script, a second call runs nothing again, and results/lab.json gets each exercise's seeds."""
    change = lab.EXERCISES["no_target_networks"]
    monkeypatch.setattr(lab, "SHORT_TRAINING", TINY)
    monkeypatch.setattr(lab, "SEEDS", (1, 2))
    monkeypatch.setattr(lab, "EXERCISES", {"maddpg": lab.EXERCISES["maddpg"],
                                           "no_target_networks": change})
    script = (ROOT / "maddpg.py").read_text()
    records = tmp_path / "lab.json"
    with contextlib.redirect_stdout(io.StringIO()):
        assert lab.lab(str(tmp_path / "out"), 2, str(records)) == 0
    assert (ROOT / "maddpg.py").read_text() == script
    written = json.loads(records.read_text())
    assert list(written) == ["maddpg", "no_target_networks"]
    assert written["no_target_networks"]["change"] == [list(pair) for pair in change[2]]
    assert all(list(w["score"]) == list(w["cpu_seconds"]) == ["1", "2"] for w in written.values())
    assert written["maddpg"]["score"] != written["no_target_networks"]["score"]
    runs = sorted((tmp_path / "out" / "lab").glob("*__s*/*/args.json"))
    assert len(runs) == 4
    records.unlink()
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert lab.lab(str(tmp_path / "out"), 2, str(records)) == 0
    assert "seed" not in printed.getvalue() and json.loads(records.read_text()) == written
    assert sorted((tmp_path / "out" / "lab").glob("*__s*/*/args.json")) == runs


def test_a_stale_line_of_the_lab_sheet_ends_the_lab_in_one_sentence(capsys):
    with pytest.raises(SystemExit) as stop:
        lab.changed_source("maddpg", [("    a line no script has", "anything")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "no longer has this line of the lab sheet" in err


# ---------------------------------------------------------------------- the lab's and the records'
def tiny_lab(monkeypatch, exercises=("maddpg", "no_target_networks"), seeds=(1, 2)):
    """The lab at TINY's budget, a few exercises on a few seeds."""
    monkeypatch.setattr(lab, "SHORT_TRAINING", TINY)
    monkeypatch.setattr(lab, "SEEDS", seeds)
    monkeypatch.setattr(lab, "EXERCISES", {name: lab.EXERCISES[name] for name in exercises})


@pytest.mark.parametrize("who, stop", [("group", signal.SIGINT), ("lab", signal.SIGINT),
                                       ("lab", signal.SIGTERM)])
def test_a_signal_stops_the_lab_in_one_sentence_and_starts_no_other_run(who, stop, tmp_path):
    """Ctrl-C to the process group, or SIGINT or SIGTERM to the lab alone, while its first run
    trains: that run is told, saves and stops, no other run starts, its scratch copy goes, and
    the lab ends in one sentence with exit status 130."""
    out, scratch = tmp_path / "out", tmp_path / "tmp"
    scratch.mkdir()
    process = subprocess.Popen(
        [sys.executable, "benchmark.py", "--lab", "--workers", "1", "--output-dir", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, env={**os.environ, "TMPDIR": str(scratch)})
    for _ in range(600):  # until the first run's marker names its process, and it trains
        markers = list((out / "lab").glob(f"*/{sweep.RUNNING}"))
        if markers and markers[0].read_text().strip() and list(markers[0].parent.glob("*/")):
            break
        time.sleep(0.1)
    child = int(markers[0].read_text().split()[1])
    (os.killpg if who == "group" else os.kill)(process.pid, stop)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 130 and "Traceback" not in stderr, stderr
    assert stderr.strip().splitlines()[-1].startswith(
        f"benchmark.py: the lab stopped by {stop.name}: the runs under way")
    assert [p.name for p in (out / "lab").iterdir() if p.is_dir()] == ["maddpg__s1"]
    assert not list((out / "lab").glob(f"*/{sweep.RUNNING}")) and not list(scratch.glob("lab-*"))
    with pytest.raises(ProcessLookupError):  # the run was told, and is gone
        os.kill(child, 0)
    assert list((out / "lab" / "maddpg__s1").glob("*/model.pt"))  # it saved what it learned


@pytest.mark.parametrize("contents", ['{"maddpg__s1": 3', "[1, 2]", '{"maddpg__s1": "x"}'])
def test_a_bad_lab_timings_file_ends_the_lab_in_one_sentence_before_any_run(contents, tmp_path,
                                                                            monkeypatch, capsys):
    tiny_lab(monkeypatch)
    (tmp_path / "lab").mkdir()
    (tmp_path / "lab" / "cpu_seconds.json").write_text(contents)
    with pytest.raises(SystemExit) as stop:
        lab.lab(str(tmp_path), 1, str(tmp_path / "lab.json"))
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "cpu_seconds.json" in err and "move it away" in err
    assert len(err.strip().splitlines()) == 1
    assert os.listdir(tmp_path / "lab") == ["cpu_seconds.json"]
    assert (tmp_path / "lab" / "cpu_seconds.json").read_text() == contents


def test_the_lab_leaves_a_run_alive_in_another_lab_and_writes_its_records_where_told(
        tmp_path, monkeypatch, capsys):
    """Two labs on one --output-dir: a run whose marker names a live process is left to it, and no
    records are written. The lab's records go to --output-dir, or beside --results: never to the
    repository's results/lab.json unless told."""
    tiny_lab(monkeypatch, exercises=("maddpg",), seeds=(1,))
    repo_records = (ROOT / "results" / lab.RECORDS).read_bytes()
    live = tmp_path / "out" / "lab" / "maddpg__s1"
    live.mkdir(parents=True)
    (live / sweep.RUNNING).write_text(f"{platform.node()} {os.getpid()}\n")
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        assert benchmark.main(["--lab", "--output-dir", str(tmp_path / "out")]) == 1
    assert "1 runs of the lab did not finish (1 of them running in another lab)" in (
        printed.getvalue())
    assert os.listdir(live) == [sweep.RUNNING]
    (live / sweep.RUNNING).unlink()
    with contextlib.redirect_stdout(io.StringIO()):
        assert benchmark.main(["--lab", "--output-dir", str(tmp_path / "out")]) == 0
        assert benchmark.main(["--lab", "--output-dir", str(tmp_path / "out"), "--results",
                               str(tmp_path / "R.md")]) == 0
    written = json.loads((tmp_path / "out" / lab.RECORDS).read_text())
    assert list(written) == ["maddpg"] and list(written["maddpg"]["score"]) == ["1"]
    assert json.loads((tmp_path / "results" / lab.RECORDS).read_text()) == written
    assert not (tmp_path / "R.md").exists()  # the lab writes no report
    assert (ROOT / "results" / lab.RECORDS).read_bytes() == repo_records


def test_a_dangling_link_where_a_run_folder_goes_is_said_and_the_rest_train(tmp_path):
    out = tmp_path / "b"
    link = folder(out, "MADDPG")
    link.parent.mkdir(parents=True)
    os.symlink(tmp_path / "nowhere", link)
    stderr = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()) as printed, contextlib.redirect_stderr(stderr):
        argv = ["--quick", "--seeds", "1", "--workers", "1", "--output-dir", str(out)]
        assert benchmark.main([*argv, "--variants", "MADDPG", "RMADDPG"]) == 1
    assert (f"failed: MADDPG, N = 3, seed 1: not run: {link} is a link to {tmp_path / 'nowhere'}, "
            "which does not exist; move it away to run it") in printed.getvalue()
    assert "Traceback" not in stderr.getvalue() and os.readlink(link) == str(tmp_path / "nowhere")
    assert rows.finished(str(folder(out, "RMADDPG")))


def full_records(quick, tmp_path):
    """tmp_path/results/runs.json: the quick sweep's records made those of a full sweep, beside
    a trained network of that name; returns the records' bytes and the network's."""
    out, _, _ = quick
    (tmp_path / "results" / "networks").mkdir(parents=True)
    text = (out / "results" / sweep.QUICK_RECORDS).read_text()
    (tmp_path / "results" / sweep.RECORDS).write_text(text.replace('"total_episodes": 64',
                                                                   '"total_episodes": 90000'))
    (tmp_path / "results" / "networks" / "maddpg__n3__s1.pt").write_bytes(b"a full run's actor")
    return ((tmp_path / "results" / sweep.RECORDS).read_bytes(),
            (tmp_path / "results" / "networks" / "maddpg__n3__s1.pt").read_bytes())


def test_a_quick_report_keeps_the_full_runs_records_and_networks(quick, tmp_path):
    """--quick --results writes its records and networks apart (runs-quick.json,
    networks-quick/): the full sweep's records and trained networks stay as they were."""
    records, network = full_records(quick, tmp_path)
    shutil.copytree(quick[0] / "runs", tmp_path / "runs")
    code, _ = run_sweep(tmp_path, "--report-only", "--results", str(tmp_path / "RESULTS.md"))
    assert code == 0
    assert (tmp_path / "results" / sweep.RECORDS).read_bytes() == records
    assert (tmp_path / "results" / "networks" / "maddpg__n3__s1.pt").read_bytes() == network
    quick_records = json.loads((tmp_path / "results" / sweep.QUICK_RECORDS).read_text())
    assert quick_records["maddpg__n3__s1"]["args"]["total_episodes"] == 64
    assert (tmp_path / "results" / "networks-quick" / "maddpg__n3__s1.pt").is_file()


def test_records_that_are_not_restored_stay_in_the_file_byte_for_byte(quick, tmp_path):
    """A record with a finished_at of 1e300 or of -5, a folder of ../../.., short progress rows,
    a line cut short, a line of no record: none is restored, and each is written back as it was;
    only a finished run of its row replaces its record."""
    out, _, _ = quick
    (tmp_path / "results").mkdir()
    lines = (out / "results" / sweep.QUICK_RECORDS).read_text().splitlines()
    good = json.loads("{" + lines[1].rstrip(",") + "}")
    (name, record), = good.items()
    bad = {"a__n3__s1": record | {"finished_at": 1e300}, "b__n3__s1": record | {"finished_at": -5},
           "c__n3__s1": record | {"folder": "../../.."},
           "d__n3__s1": record | {"progress": [[1, 2]]}}
    bad_lines = [f"{json.dumps(k)}: {json.dumps(v)}" for k, v in bad.items()]
    bad_lines += ['"e__n3__s1": {"finished_at": 17', "a line of no record"]
    text = "{\n" + ",\n".join([*bad_lines, *[line.rstrip(",") for line in lines[1:-1]]]) + "\n}\n"
    (tmp_path / "results" / sweep.QUICK_RECORDS).write_text(text)
    code, _ = run_sweep(tmp_path, "--report-only", "--results", str(tmp_path / "RESULTS.md"))
    assert code == 0
    after = (tmp_path / "results" / sweep.QUICK_RECORDS).read_text()
    for line in bad_lines:
        assert line in after.splitlines() or line + "," in after.splitlines(), line
    assert sorted(json.loads("{" + line.rstrip(",") + "}").popitem()[0]
                  for line in after.splitlines()[1:-1] if line.startswith('"')
                  and not line.startswith('"e__')) == sorted([*bad, *ROWS_RUN_NAMES])


ROWS_RUN_NAMES = [rows.run_name(row, 3, 1) for row in ROWS]


@pytest.mark.parametrize("pid", ["0", "-1", "+5"])
def test_a_marker_of_no_single_process_counts_as_no_run(pid, tmp_path):
    """os.kill(0, 0) and os.kill(-1, 0) ask after a process group and every process, and succeed."""
    (tmp_path / sweep.RUNNING).write_text(f"{platform.node()} {pid}\n")
    assert not sweep.running_elsewhere(str(tmp_path))


def test_the_attention_picture_draws_eq_2s_weights_of_the_shipped_network(tmp_path):
    """Each drawn step's a_ij is a distribution over N(i), i and its comm-graph neighbours (rows
    sum to 1, zero elsewhere); the picture goes to --output-dir, the repository's stays."""
    frames, graphs, weights = attention.attention_episode()
    assert len(weights) == len(graphs) == len(frames) - 1 == max(attention.STEPS) + 1
    for a, adj in zip(weights, graphs):
        reach = adj | np.eye(len(adj), dtype=bool)
        assert np.allclose(a.sum(axis=1), 1, atol=1e-5) and (a[~reach] == 0).all()
    assert any((a[adj] > 0.05).any() for a, adj in zip(weights, graphs))  # it hears neighbours
    repository = (ROOT / "results" / attention.PICTURE).read_bytes()
    with contextlib.redirect_stdout(io.StringIO()):
        assert benchmark.main(["--attention-picture", "--output-dir", str(tmp_path)]) == 0
    assert (tmp_path / attention.PICTURE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (ROOT / "results" / attention.PICTURE).read_bytes() == repository

"""benchmark.py: the quick sweep end to end, resuming, printed commands, and a failed run that spares the rest."""

import contextlib
import io
import os
import runpy
import shlex
import subprocess
import sys

import pytest

from conftest import ROOT

benchmark = runpy.run_path(str(ROOT / "benchmark.py"), run_name="benchmark_module")
ROWS = ["MADDPG", "GT on critic and actor"]


def sweep(out, *flags, variants=ROWS):
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        code = benchmark["main"](["--quick", "--seeds", "1", "--workers", "2", "--output-dir", str(out),
                                  "--variants", *variants, *flags])
    return code, stdout.getvalue()


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("benchmark")
    return out, *sweep(out)


def test_quick_sweep_writes_runs_curves_and_table(quick):
    out, code, printed = quick
    assert code == 0
    for variant in ROWS:
        assert benchmark["finished"](str(out / "runs" / f"{benchmark['slug'](variant)}__n3__s1"))
    for name in benchmark["FIGURES"]:
        assert (out / name).is_file()
    table = (out / "table.md").read_text()
    assert all(f"| {row} |" in table for row in [*ROWS, "oracle", "random"])
    assert "zero-shot" in table  # the graph transformer was also evaluated on 6 and 9 UAVs


def test_a_second_sweep_skips_finished_runs(quick):
    out, _, _ = quick
    before = sorted(os.listdir(out / "runs" / "maddpg__n3__s1"))
    code, printed = sweep(out)
    assert code == 0 and "2 finished before, 0 to run" in printed
    assert sorted(os.listdir(out / "runs" / "maddpg__n3__s1")) == before


def test_printed_commands_run(tmp_path):
    code, printed = sweep(tmp_path, "--print-commands", variants=["Graph"])
    lines = printed.strip().splitlines()
    assert code == 0 and len(lines) == 1 and not (tmp_path / "runs").exists()
    argv = shlex.split(lines[0])
    assert argv[:2] == ["python", "graph_maddpg.py"] and "--eval-num-agents" in argv
    done = subprocess.run([sys.executable, *argv[1:]], cwd=ROOT, capture_output=True)
    assert done.returncode == 0 and benchmark["finished"](str(tmp_path / "runs" / "graph__n3__s1"))


def test_a_failed_run_is_reported_and_the_rest_go_on(tmp_path, monkeypatch):
    monkeypatch.setitem(benchmark["VARIANTS"], "Broken", ("maddpg", ["--no-such-flag"]))
    code, printed = sweep(tmp_path, variants=["Broken", "MADDPG"])
    assert code == 1
    assert "failed: Broken, N = 3, seed 1: exit code 2" in printed
    assert benchmark["finished"](str(tmp_path / "runs" / "maddpg__n3__s1"))
    assert "unrecognized arguments: --no-such-flag" in (tmp_path / "runs" / "broken__n3__s1" / "log.txt").read_text()

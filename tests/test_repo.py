"""The repository's promises: the README's quick start is what CI runs."""

import json
import os
import pathlib
import re


ROOT = pathlib.Path(__file__).resolve().parent.parent


def quick_start_commands():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_quick_start_has_the_run_and_the_test_command():
    run, test = quick_start_commands()
    assert run.startswith("pip install -r requirements.txt && python ")
    assert test == "pip install -r requirements.txt && python -m pytest"


def test_ci_runs_the_readme_test_command_verbatim():
    ci_lines = (ROOT / ".ci" / "run").read_text().splitlines()
    assert quick_start_commands()[1] in ci_lines


def test_quick_start_script_exists():
    script = quick_start_commands()[0].split("&& python ", 1)[1].split()[0]
    assert (ROOT / script).is_file()


def test_no_python_line_is_longer_than_100_characters():
    long = [f"{path.relative_to(ROOT)}:{number}" for path in sorted(ROOT.rglob("*.py"))
            if ".venv" not in path.parts
            for number, line in enumerate(path.read_text().splitlines(), 1) if len(line) > 100]
    assert not long, long


def test_torch_is_pinned_to_the_release_the_records_ran_on():
    requirements = (ROOT / "requirements.txt").read_text().splitlines()
    assert "torch==2.13.0" in requirements


def test_the_readme_is_a_front_door():
    """At most 10,000 bytes, the paper's DOI, no commit hash standing in for a description, and
    every docs/ page it links is there (and every one there is linked)."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.encode()) <= 10_000 and "10.3389/fnbot.2023.1185169" in readme
    for page in [readme, *(p.read_text() for p in (ROOT / "docs").glob("*.md"))]:
        assert not re.search(r"\bcommit [0-9a-f]{7}\b", page)
    linked = set(re.findall(r"\]\((docs/[\w-]+\.md)\)", readme))
    assert linked == {f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md")}


def test_results_md_is_the_benchmarks_own_report():
    """RESULTS.md is written by the command the README gives (or by its --report-only, which runs
    nothing more, or --re-evaluate, which evaluates the same models again), and every curve it shows
    is in the repo.
    """
    command = re.search(r"```bash\n(python benchmark\.py [^\n]*--results RESULTS\.md)\n```",
                        (ROOT / "README.md").read_text()).group(1)
    report = (ROOT / "RESULTS.md").read_text()
    assert re.search(f"Written by `{re.escape(command)}( --report-only| --re-evaluate)?`", report)
    for picture in re.findall(r"\]\((results/[\w.]+\.png)\)", report):
        assert (ROOT / picture).is_file(), picture
    # the records a fresh clone resumes from name no folder of the machine that ran them
    with open(ROOT / "results" / "runs.json") as f:
        records = json.load(f)
    paths = [r["args"][k] for r in records.values() for k in ("output_dir", "init_from")]
    assert records and not [p for p in paths if os.path.isabs(p)]

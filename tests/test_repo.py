"""The repository's promises: the README's quick start is what CI runs."""

import json
import os
import pathlib
import re

from conftest import changed_lines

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


def test_torch_is_pinned_to_the_local_cpu_wheel():
    requirements = (ROOT / "requirements.txt").read_text().splitlines()
    assert "torch==2.13.0" in requirements


def test_readme_diff_sizes_are_current():
    """The README's reading order and docs/variants.md state each pair's diff size."""
    for page in ("README.md", "docs/variants.md"):
        claims = re.findall(r"`diff (\w+)\.py (\w+)\.py`: (\d+) changed lines",
                            (ROOT / page).read_text())
        assert len(claims) == 3, page
        for a, b, claimed in claims:
            assert changed_lines(a, b) == int(claimed), (page, a, b)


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


def table_lines(text, after):
    """The table lines of the text's section that starts at `after`, up to the next section."""
    section = text.split(after, 1)[1].split("\n## ", 1)[0]
    return [line for line in section.splitlines() if line.startswith("|")]


def test_the_readmes_results_table_is_the_reports_own():
    """The README copies RESULTS.md's table in short, every line of it, and types no number."""
    readme, report = (ROOT / "README.md").read_text(), (ROOT / "RESULTS.md").read_text()
    table = table_lines(readme, "## Results")
    assert table and table == table_lines(report, "In short")


def test_the_memory_pages_table_is_the_reports_own():
    """docs/memory.md holds RESULTS.md's memory table as it is, below the probe's table."""
    page, report = (ROOT / "docs" / "memory.md").read_text(), (ROOT / "RESULTS.md").read_text()
    memory = table_lines(report, "## When memory matters")
    readme_lines = table_lines(page, "# When memory matters")
    assert memory and readme_lines[-len(memory):] == memory

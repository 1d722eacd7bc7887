"""The figures the pages read from a source are the source's: RESULTS.md's tables, the records in
results/runs.json, the probes' printed tables and the diffs' sizes. A new sweep or a changed
script fails here, with the text to write, until the page says it."""

import contextlib
import functools
import io
import json
import re
import shlex

import pytest

import benchmark
import env_wargame
from benchmarking import memory, planners, rows, sweep, tables
from conftest import ROOT, changed_lines

OLDER_BUDGETS = "of the budgets before today's"
"""what the pages that read the records say while some record trained with other Args than its
row's today"""
DIFFS = [("maddpg", "rmaddpg"), ("maddpg", "graph_maddpg"),
         ("graph_maddpg", "graph_transformer_maddpg")]
"""the three lessons of the README's reading order"""


def page(name):
    return (ROOT / name).read_text()


def table_lines(text, after):
    """The table lines of the text's section that starts at `after`, up to the next section."""
    section = text.split(after, 1)[1].split("\n## ", 1)[0]
    return [line for line in section.splitlines() if line.startswith("|")]


def cells(lines):
    """A markdown table's lines as {first cell: {column heading: cell}}."""
    def split(line):
        return [cell.strip() for cell in line.strip().strip("|").split(" | ")]

    heading = split(lines[0])
    return {split(line)[0]: dict(zip(heading, split(line))) for line in lines[2:]}


@functools.cache
def records():
    with open(ROOT / "results" / "runs.json") as f:
        return json.load(f)


def per_seed(row, field, digits, num_agents=3):
    """A figure of a row's 3-UAV runs in results/runs.json (at another N: their zero-shot
    evaluation), seed by seed, then its mean ± std as RESULTS.md writes it: `0.95 / 0.92 (0.94 ±
    0.02)`."""
    evaluations = [records()[name]["eval"] for seed in (1, 2, 3)
                   if (name := rows.run_name(row, 3, seed)) in records()]
    values = [(e if num_agents == 3 else e["by_num_agents"][str(num_agents)])[field]
              for e in evaluations]
    return f"{' / '.join(f'{v:.{digits}f}' for v in values)} ({tables.mean_std(values, digits)})"


def seeds_line(row):
    """Score and success of a row's seeds on 3 UAVs, as an exercise's answer gives them."""
    return (f"score {per_seed(row, 'normalized_score', 3)}, "
            f"success {per_seed(row, 'success_rate', 2)}")


@functools.cache
def memory_probe():
    return memory.probe_table()


@functools.cache
def planner_probe():
    """The planners at N = 3 and 6, the columns a test can afford (the probe's N = 20 takes half
    a minute)."""
    return planners.planner_table(num_agents=(3, 6))


def baselines_answer():
    found = env_wargame.baselines(3)
    random, oracle = found["random"], found["oracle"]
    return [f"team return {random['team_return']:.2f}, success {random['success_rate']:.2f}",
            f"team return {oracle['team_return']:.2f}, success {oracle['success_rate']:.2f}",
            f"{oracle['steps_to_goal_mean']:.1f} steps"]


def memory_probe_answer():
    probe = cells(memory_probe().splitlines())
    return [f"{label}, {probe['k = 10'][column]} at k = 10 and {probe['k = 25'][column]} at k = 25"
            for label, column in [("coasting", "memoryless: coast"),
                                  ("holding its velocity", "hold velocity"),
                                  ("its speed scripted as a memory", "speed as memory")]]


def planner_probe_answer():
    return [f"{name.split(': ')[-1]}: {cell['N = 3']} on 3 UAVs, {cell['N = 6']} on 6"
            for name, cell in cells(planner_probe().splitlines()).items()]


ZERO_SHOT_ROWS = {"the main command": "GT on critic and actor",
                  "graph filters in its script": "GT script, graph filters",
                  "graph_maddpg.py": "Graph"}

ANSWERS = {
    1: lambda: [f"`diff {a}.py {b}.py`: {changed_lines(a, b)} changed lines" for a, b in DIFFS],
    2: baselines_answer,
    3: memory_probe_answer,
    4: planner_probe_answer,
    5: lambda: [f"`--no-rnn`: {seeds_line('GT script, no RNN')}",
                f"the main command: {seeds_line('GT on critic and actor')}"],
    6: lambda: [f"MADDPG: {seeds_line('MADDPG, memory world')}",
                f"R-MADDPG: {seeds_line('RMADDPG, memory world')}"],
    7: lambda: [f"{label}: success {per_seed(row, 'success_rate', 2, 6)} on 6 UAVs and "
                f"{per_seed(row, 'success_rate', 2, 9)} on 9"
                for label, row in ZERO_SHOT_ROWS.items()],
}
"""docs/exercises.md's measured answers, each exercise's, read from where the exercise says"""


def exercises():
    """docs/exercises.md's exercises by number: their "**Measured.**" paragraphs."""
    found = re.findall(r"\n## (\d+)\. .*?\*\*Measured\.\*\*(.*?)(?=\n\n|\Z)",
                       page("docs/exercises.md"), re.S)
    return {int(number): " ".join(text.split()) for number, text in found}


def test_the_lab_sheet_has_six_to_eight_exercises_each_with_a_command_and_its_answer():
    sheet = page("docs/exercises.md")
    numbers = [int(n) for n in re.findall(r"\n## (\d+)\. ", sheet)]
    assert 6 <= len(numbers) <= 8 and numbers == list(range(1, len(numbers) + 1))
    assert sorted(exercises()) == numbers == sorted(ANSWERS)
    for section in re.split(r"\n## \d+\. ", sheet)[1:]:
        assert "```bash\n" in section and "**Question.**" in section


@pytest.mark.parametrize("number", sorted(ANSWERS))
def test_each_answer_on_the_lab_sheet_is_its_sources(number):
    """Every figure of an exercise's answer is read from its source, and it types no other."""
    measured, expected = exercises()[number], ANSWERS[number]()
    missing = [text for text in expected if " ".join(text.split()) not in measured]
    assert not missing, f"exercise {number} should say: {missing}"
    typed = [x for x in re.findall(r"-?\d+\.\d+", measured)
             if not any(re.search(rf"(?<![\d.]){re.escape(x)}(?![\d])", e) for e in expected)]
    assert not typed, f"exercise {number} types figures no source gives: {typed}"


def test_diff_sizes_are_current():
    """The README's reading order and docs/variants.md state each pair's diff size."""
    for name in ("README.md", "docs/variants.md"):
        claims = re.findall(r"`diff (\w+)\.py (\w+)\.py`: (\d+) changed lines", page(name))
        assert [(a, b) for a, b, _ in claims] == DIFFS, name
        for a, b, claimed in claims:
            assert changed_lines(a, b) == int(claimed), (name, a, b)


def test_the_readmes_results_table_is_the_reports_own():
    """The README copies RESULTS.md's table in short, every line of it, and types no number."""
    table = table_lines(page("README.md"), "## Results")
    assert table and table == table_lines(page("RESULTS.md"), "In short")


def test_the_memory_page_holds_the_probes_table_and_the_reports():
    """docs/memory.md holds `benchmark.py --memory-probe`'s table as it prints, then RESULTS.md's
    memory table as it is."""
    memory_page = table_lines(page("docs/memory.md"), "# When memory matters")
    probe, report = memory_probe().splitlines(), table_lines(page("RESULTS.md"),
                                                             "## When memory matters")
    assert report and memory_page == probe + report


def test_the_scale_pages_planner_table_is_the_probes():
    """docs/scale.md's planner table at N = 3 and 6 is `benchmark.py --planner-probe`'s."""
    printed = cells(planner_probe().splitlines())
    after = page("docs/scale.md").split("`python benchmark.py --planner-probe`", 1)[1]
    written = cells(re.search(r"\n(\|.*\|\n)+", after).group(0).strip().splitlines())
    assert {row: {k: written[row][k] for k in cell} for row, cell in printed.items()} == printed


def test_the_pages_say_the_records_are_of_older_budgets_exactly_while_they_are(tmp_path):
    """Restored as a fresh clone restores them, for the README's sweep: a record that trained with
    other Args than its row's today is left out (sweep.trained_apart). The README and the lab
    sheet, which read the records, say so while one is, and stop saying it once none is."""
    command = re.search(r"```bash\npython benchmark\.py ([^\n]*--results RESULTS\.md)\n```",
                        page("README.md")).group(1)
    args = benchmark.parse_args([*shlex.split(command.replace("RESULTS.md",
                                                              str(ROOT / "RESULTS.md"))),
                                 "--output-dir", str(tmp_path)])
    plan = rows.plan(args.variants, args.seeds, args.num_agents, args.seeds_at_scale)
    with contextlib.redirect_stderr(io.StringIO()):
        sweep.restore_records(args, plan)
    recorded = [p for p in plan if rows.run_name(*p) in records()]
    apart = [p for p in recorded if not rows.finished(rows.run_folder(args, *p))]
    for name in ("README.md", "docs/exercises.md"):
        assert (OLDER_BUDGETS in " ".join(page(name).split())) == bool(apart), (name, apart[:3])

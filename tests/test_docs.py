"""The figures the pages read from a source are the source's: RESULTS.md's tables, the records in
results/runs.json, the probes' printed tables and the diffs' sizes. A new sweep or a changed
script fails here, with the text to write, until the page says it."""

import argparse
import contextlib
import functools
import io
import json
import re
import shlex

import numpy as np
import pytest

import benchmark
import env_wargame
from benchmarking import attention, lab, memory, planners, rows, sweep, tables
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


def record(row, seed):
    """The record of a row's 3-UAV run of that seed, None where there is none of today's Args
    (one a fresh clone would not restore)."""
    found = records().get(rows.run_name(row, 3, seed))
    today = found and not sweep.trained_apart(argparse.Namespace(quick=False), found["args"], row,
                                              3, seed)
    return found if today else None


def per_seed(row, field, digits, num_agents=3):
    """A figure of a row's 3-UAV runs of today's Args in results/runs.json (at another N: their
    zero-shot evaluation), seed by seed, then its mean ± std as RESULTS.md writes it: `0.95 / 0.92
    (0.94 ± 0.02)`."""
    evaluations = [found["eval"] for seed in (1, 2, 3) if (found := record(row, seed))]
    values = [(e if num_agents == 3 else e["by_num_agents"][str(num_agents)])[field]
              for e in evaluations]
    return f"{' / '.join(f'{v:.{digits}f}' for v in values)} ({tables.mean_std(values, digits)})"


def flattens_by(recorded):
    """Where a record's curve flattens (tables.flattens_by), in thousands of episodes."""
    curve = [dict(zip(sweep.RECORDED_COLUMNS, row)) for row in recorded["progress"]]
    return tables.thousands(tables.flattens_by(curve))


def training_seconds(recorded):
    return float(recorded["progress"][-1][sweep.RECORDED_COLUMNS.index("wall_time")])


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


MEMORY_ROWS = {"R-MADDPG against MADDPG": ("RMADDPG", "MADDPG"),
               "the main command against `--no-rnn`": ("GT on critic and actor",
                                                       "GT script, no RNN")}
"""the record rows the lab's exercise 6 reads, each pair with memory first, by its label"""
TRAINED_ROWS = {row for pair in MEMORY_ROWS.values() for world in ("", ", memory world")
                for row in (pair[0] + world, pair[1] + world)}
"""the rows whose records on 3 UAVs the lab's answers read"""


@functools.cache
def lab_records():
    with open(ROOT / "results" / "lab.json") as f:
        return json.load(f)


def lab_range(name):
    """An exercise's short training over seeds 1-5, as the answers give it: `score 0.157 to
    0.245 (mean 0.194), success 0.00 to 0.04`."""
    found = lab_records()[name]
    scores, successes = found["score"].values(), found["success"].values()
    return (f"score {min(scores):.3f} to {max(scores):.3f} (mean "
            f"{sum(scores) / len(scores):.3f}), success {min(successes):.2f} to "
            f"{max(successes):.2f}")


def lab_lines(*names):
    return [f"{LAB_LABELS[name]}: {lab_range(name)}" for name in names]


def lab_change(name, unchanged):
    """A change's answer: its range, the unchanged script's, and on how many seeds it scored
    above the unchanged script's run of the same seed."""
    scores, base = lab_records()[name]["score"], lab_records()[unchanged]["score"]
    above = sum(scores[seed] > base[seed] for seed in scores)
    return [*lab_lines(name, unchanged), f"above it on {above} of the 5 seeds"]


LAB_LABELS = {"maddpg": "maddpg.py", "rmaddpg": "rmaddpg.py", "graph_maddpg": "graph_maddpg.py",
              "transformer_common_flags": "graph_transformer_maddpg.py on the same flags",
              "graph_transformer_maddpg": "graph_transformer_maddpg.py with its smaller rounds",
              "eq2_as_printed": "Eq. (2) as printed", "no_edge_features": "without edge features",
              "no_target_networks": "without target networks", "policy_delay_1": "every round"}


def mean(values):
    return sum(values) / len(values)


def training_return_answer():
    """Exercise 3's bar: the transformer's team return at the end of its training, over seeds."""
    ends = lab_records()["graph_transformer_maddpg"]["team_return_at_end"].values()
    return [f"the bar's team_return at the end: {min(ends):.1f} to {max(ends):.1f}"]


def collisions_answer(name, unchanged):
    collisions = [mean(list(lab_records()[n]["collisions"].values())) for n in (name, unchanged)]
    return [f"{collisions[0]:.2f} collisions an episode against {collisions[1]:.2f}"]


def critic_loss_answer(name, unchanged):
    """Exercise 9's progress.csv: the critic loss at its largest and at the end, over seeds, and
    seed 1's with the episode of its largest."""
    said = []
    for label, run in (("without target networks", name), ("unchanged", unchanged)):
        losses = lab_records()[run]["critic_loss"]
        largest, end = ([l[key] for l in losses.values()] for key in ("largest", "at_end"))
        said.append(f"{label}, the critic loss at its largest {min(largest):,.2f} to "
                    f"{max(largest):,.2f}, at the end {min(end):,.2f} to {max(end):,.2f}")
        one = losses["1"]
        said.append(f"{label}, seed 1: {one['largest']:,.2f} at episode "
                    f"{one['largest_at_episode']:,}, {one['at_end']:,.2f} at the end")
    return said


def seconds_answer(name, unchanged):
    seconds = [mean(list(lab_records()[n]["cpu_seconds"].values())) for n in (name, unchanged)]
    return [f"{seconds[0]:.0f} s of CPU a run against {seconds[1]:.0f} s"]


def attention_answer():
    """Exercise 11's picture: the weights a UAV gives itself and a neighbour at the steps drawn."""
    _, graphs, weights = attention.attention_episode()
    drawn = [(weights[t], graphs[t]) for t in attention.STEPS]
    own = [w for a, _ in drawn for w in np.diag(a)]
    others = [w for a, adj in drawn for w in a[adj]]
    return [f"a UAV gives itself {min(own):.2f} to {max(own):.2f} of its attention",
            f"a neighbour {min(others):.2f} to {max(others):.2f}"]


def networks_answer():
    main, stage = (records()[rows.run_name(*run)]["eval"]["by_num_agents"]
                   for run in rows.TRAINED_NETWORKS[3:])
    return [f"success {main[n]['success_rate']:.2f} on {n} UAVs" for n in ("6", "9")] + [
        f"success {stage[n]['success_rate']:.2f} on {n}" for n in ("9", "12", "20")]


def memory_answer():
    return [f"{label}, {world}: {seeds_line(row + suffix)} against {seeds_line(twin + suffix)}"
            for label, (row, twin) in MEMORY_ROWS.items()
            for world, suffix in (("the default world", ""), ("reported every 25 steps",
                                                              ", memory world"))]


ANSWERS = {
    1: lambda: [f"`diff {a}.py {b}.py`: {changed_lines(a, b)} changed lines" for a, b in DIFFS],
    2: baselines_answer,
    3: lambda: lab_lines("maddpg", "rmaddpg", "graph_maddpg", "transformer_common_flags",
                         "graph_transformer_maddpg") + training_return_answer(),
    4: networks_answer,
    5: memory_probe_answer,
    6: memory_answer,
    7: lambda: lab_change("eq2_as_printed", "graph_transformer_maddpg") + collisions_answer(
        "eq2_as_printed", "graph_transformer_maddpg"),
    8: lambda: lab_change("no_edge_features", "graph_transformer_maddpg"),
    9: lambda: lab_change("no_target_networks", "maddpg") + critic_loss_answer(
        "no_target_networks", "maddpg"),
    10: lambda: lab_change("policy_delay_1", "graph_transformer_maddpg") + seconds_answer(
        "policy_delay_1", "graph_transformer_maddpg"),
    11: attention_answer,
}
"""docs/lab-answers.md's measured answers, each exercise's, read from where the exercise says"""


def sections(name):
    """A lab page's exercises {number: (title, text)}."""
    found = re.findall(r"\n## (\d+)\. (.*?)\n(.*?)(?=\n## |\Z)", page(name), re.S)
    return {int(number): (title, text) for number, title, text in found}


def exercises():
    """docs/lab-answers.md's exercises by number: each whole, its "**Measured.**" paragraph and
    its prose, so that no figure of it is typed."""
    return {number: " ".join(text.split("**Measured.**", 1)[1].split())
            for number, (_, text) in sections("docs/lab-answers.md").items()}


def test_the_lab_sheet_and_its_answers_have_the_same_exercises_within_a_period():
    """docs/lab.md gives each exercise its minutes (75 in all, at most, of a 90-minute period), a
    command, what to read and the question, besides a setup paragraph and what to cut when time
    runs short; docs/lab-answers.md has the same exercises, each with its answer."""
    sheet, key = sections("docs/lab.md"), sections("docs/lab-answers.md")
    assert sorted(sheet) == list(range(1, len(sheet) + 1)) == sorted(ANSWERS)
    assert [title for title, _ in sheet.values()] == [title for title, _ in key.values()]
    minutes = [int(re.search(r"\((\d+) minutes\)$", title).group(1)) for title, _ in
               sheet.values()]
    assert sum(minutes) <= 75
    for title, text in sheet.values():
        assert "```" in text and "**Read.**" in text and "**Question.**" in text, title
        assert "**Measured.**" not in text, title
    assert "## Objectives" in page("docs/lab.md") and sorted(exercises()) == sorted(ANSWERS)
    assert all(f"## {part}" in page("docs/lab.md") for part in ("Before class",
                                                                "If time runs short"))


def test_the_lab_sheet_shows_each_change_and_command_of_the_labs_runs():
    """Each code change of benchmarking/lab.py is on the sheet line for line, old and new, and
    each old line is in its script exactly once (so the sheet has not gone stale); the sheet's
    commands of exercises 3 and 10 are the lab's."""
    sheet = page("docs/lab.md")
    for name, (script, _, change) in lab.EXERCISES.items():
        lab.changed_source(script, change)  # ends the test in one sentence when stale
        for old, new in change:
            assert all(line.strip() in sheet for line in (old + "\n" + new).splitlines()), name
    flat = " ".join(sheet.replace("\\\n", " ").split())
    for name in ("maddpg", "policy_delay_1"):
        assert lab_records()[name]["command"] in flat, name


def minutes_in_all(recorded):
    """A recorded run's minutes from its start (its folder is named by that second) to its eval."""
    return (recorded["finished_at"] - int(recorded["folder"].rsplit("__", 1)[1])) / 60


def test_the_lab_records_are_the_labs_runs_today():
    """results/lab.json holds every exercise of benchmarking/lab.py, seeds 1-5, with the command
    and the change it ran, and the seconds of each run."""
    assert list(lab_records()) == list(lab.EXERCISES)
    for name, found in lab_records().items():
        assert found["command"] == " ".join(["python", *lab.command(name)]), name
        assert found["change"] == [list(pair) for pair in lab.EXERCISES[name][2]], name
        assert list(found["score"]) == list(found["cpu_seconds"]) == [str(s) for s in lab.SEEDS]


def test_the_lab_answers_give_the_seconds_of_its_runs():
    seconds = [s for found in lab_records().values() for s in found["cpu_seconds"].values()]
    said = " ".join(page("docs/lab-answers.md").split("\n## 1. ", 1)[0].split())
    assert f"{min(seconds):.0f} to {max(seconds):.0f} s a run" in said


@pytest.mark.parametrize("number", sorted(ANSWERS))
def test_each_answer_on_the_lab_sheet_is_its_sources(number):
    """Every figure of an exercise's answer is read from its source, and it types no other."""
    measured, expected = exercises()[number], ANSWERS[number]()
    missing = [text for text in expected if " ".join(text.split()) not in measured]
    assert not missing, f"exercise {number} should say: {missing}"
    typed = [x for x in re.findall(r"-?\d+\.\d+", measured)
             if not any(re.search(rf"(?<![\d.]){re.escape(x)}(?![\d])", e) for e in expected)]
    assert not typed, f"exercise {number} types figures no source gives: {typed}"


def test_the_quick_start_gives_the_main_commands_run_of_the_sweep():
    """The quick start's minutes, training seconds and first evaluation line are seed 1's of the
    main command's row, as the sweep recorded it (its folder is named by the second it started)."""
    recorded = record("GT on critic and actor", 1)
    minutes = minutes_in_all(recorded)
    e = recorded["eval"]
    expected = [f"{minutes:.0f} minutes in all, {training_seconds(recorded):,.0f} s of training",
                f"`eval N=3: normalized score {e['normalized_score']:.3f}, success "
                f"{e['success_rate']:.2f}, steps to goal {e['steps_to_goal_mean']:.1f}, ...`"]
    quick_start = " ".join(page("README.md").split("## Quick start", 1)[1]
                           .split("\n## ", 1)[0].split())
    assert [text for text in expected if text not in quick_start] == []


def test_the_rmaddpg_seed_table_is_its_records():
    """docs/variants.md's table of R-MADDPG's seeds on 3 UAVs is the sweep's records."""
    runs = [record("RMADDPG", seed) for seed in (1, 2, 3)]
    evaluations = [r["eval"] for r in runs]
    expected = [f"| {seed} | {e['normalized_score']:.3f} | {e['success_rate']:.2f} | "
                f"{e['steps_to_goal_mean']:.1f} | {flattens_by(r)} | {training_seconds(r):,.0f} |"
                for seed, r, e in zip((1, 2, 3), runs, evaluations)]
    expected.append(" | ".join(["| mean ± std", *[
        tables.mean_std([e[key] for e in evaluations], digits) for key, digits in
        (("normalized_score", 3), ("success_rate", 2), ("steps_to_goal_mean", 1))],
        "-", f"{tables.mean_std([training_seconds(r) for r in runs], 0)} |"]))
    written = table_lines(page("docs/variants.md"), "`python rmaddpg.py --seed S`")
    assert written[2:] == expected


BUDGET_ROWS = {"maddpg.py": "MADDPG", "rmaddpg.py": "RMADDPG", "graph_maddpg.py": "Graph",
               "graph_transformer_maddpg.py": "GT on critic and actor"}


def test_the_budget_tables_now_is_the_sweeps():
    """docs/update-cost.md's budgets table: each cell's "now", after its arrow, is the row's
    seeds 1-3 in the records."""
    written = cells(table_lines(page("docs/update-cost.md"), "## The budgets, seeds 1-3"))
    for script, row in BUDGET_ROWS.items():
        runs = [record(row, seed) for seed in (1, 2, 3)]
        zero_shot = [z for r in runs if (z := (r["eval"]["by_num_agents"] or {}).get("6"))]
        now = {"episodes": f"{runs[0]['args']['total_episodes']:,}",
               "training s, seeds 1 / 2 / 3": " / ".join(f"{training_seconds(r):,.0f}"
                                                          for r in runs),
               "score, N = 3": tables.mean_std([r["eval"]["normalized_score"] for r in runs], 3),
               "success": f"{sum(r['eval']['success_rate'] for r in runs) / 3:.2f}",
               "zero-shot N = 6 success": f"{sum(z['success_rate'] for z in zero_shot) / 3:.2f}"
               if zero_shot else "-",
               "the curve flattens by": " / ".join(flattens_by(r) for r in runs)}
        assert {k: written[f"`{script}`"][k].split(" → ")[-1] for k in now} == now, script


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


def readme_sweep(output_dir):
    """The README's sweep command's args and plan, its records restored into output_dir as a
    fresh clone restores them."""
    command = re.search(r"```bash\npython benchmark\.py ([^\n]*--results RESULTS\.md)\n```",
                        page("README.md")).group(1)
    args = benchmark.parse_args([*shlex.split(command.replace("RESULTS.md",
                                                              str(ROOT / "RESULTS.md"))),
                                 "--output-dir", str(output_dir)])
    plan = rows.plan(args.variants, args.seeds, args.num_agents, args.seeds_at_scale)
    with contextlib.redirect_stderr(io.StringIO()):
        sweep.restore_records(args, plan)
    return args, plan


def test_the_readme_gives_the_sweeps_runs_and_core_hours(tmp_path):
    """Once every run of the README's sweep is recorded on today's Args, the README gives their
    number and the hours of one core they took, each run from its start to its evaluation."""
    args, plan = readme_sweep(tmp_path)
    done = [records()[rows.run_name(*p)] for p in plan
            if rows.finished(rows.run_folder(args, *p))]
    if len(done) == len(plan):
        hours = sum(minutes_in_all(r) for r in done) / 60
        said = " ".join(page("README.md").split())
        assert f"{len(plan)} runs ({hours:.1f} hours of one core" in said


def test_the_pages_say_the_records_are_of_older_budgets_exactly_while_they_are(tmp_path):
    """Restored as a fresh clone restores them, for the README's sweep: a record that trained with
    other Args than its row's today is left out (sweep.trained_apart). The README and the lab
    sheet, which read the records (the lab sheet its rows' on 3 UAVs), say so while one is, and
    stop saying it once none is."""
    args, plan = readme_sweep(tmp_path)
    recorded = [p for p in plan if rows.run_name(*p) in records()]
    apart = [p for p in recorded if not rows.finished(rows.run_folder(args, *p))]
    on_the_sheet = [p for p in apart if p[1] == 3 and p[0] in TRAINED_ROWS]
    for name, older in (("README.md", apart), ("docs/lab-answers.md", on_the_sheet)):
        assert (OLDER_BUDGETS in " ".join(page(name).split())) == bool(older), (name, older[:3])

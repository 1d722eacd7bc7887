"""The four scripts stay a lesson in diffs: shared blocks identical, each diff within its budget."""

import re
import shutil

import pytest

from conftest import ALGORITHMS, ROOT, changed_lines

MARKER = re.compile(r"^\s*# (TRY NOT TO MODIFY|ALGO LOGIC):(.*)$")
MEASURED_DIFFS = {("maddpg", "rmaddpg"): 101,
                  ("maddpg", "graph_maddpg"): 154,
                  ("graph_maddpg", "graph_transformer_maddpg"): 247}
"""changed lines (`diff a.py b.py | grep -c '^[<>]'`) of each pair as the README states them"""
DIFF_BUDGETS = {pair: round(1.1 * count) for pair, count in MEASURED_DIFFS.items()}
"""what a pair may use: its measured count and 10% for comments a maintainer adds"""


def blocks(script):
    """[(kind, title, text)] for every marked block: a marker line and all lines up to the next
    marker."""
    found = []
    for line in (ROOT / f"{script}.py").read_text().splitlines():
        match = MARKER.match(line)
        if match:
            found.append((match.group(1), match.group(2).strip(), []))
        elif found:
            found[-1][2].append(line)
    return [(kind, title, "\n".join(lines).rstrip()) for kind, title, lines in found]


def shared_blocks(script):
    return [(title, text) for kind, title, text in blocks(script) if kind == "TRY NOT TO MODIFY"]


def test_maddpg_marks_its_shared_and_algorithm_blocks():
    kinds = {kind for kind, _, _ in blocks("maddpg")}
    assert kinds == {"TRY NOT TO MODIFY", "ALGO LOGIC"}
    titles = [title for title, _ in shared_blocks("maddpg")]
    assert len(titles) == len(set(titles)) >= 6
    assert any("command line" in t for t in titles) and any("seeding" in t for t in titles)


def in_order(lines, marks):
    """Whether each mark is on a line after the previous mark's: the first such line each."""
    at = -1
    for mark in marks:
        at = next((i for i in range(at + 1, len(lines)) if mark in lines[i]), None)
        if at is None:
            return False
    return True


@pytest.mark.parametrize("script", ALGORITHMS)
def test_the_algorithm_comes_before_its_plumbing(script):
    """Args, then the networks, then the command line and checkpoints, then the training loop, in
    which the critic target (Eq. 7) comes before the critic loss (Eq. 6), and that before the actor
    loss (Eq. 9) and the soft target update."""
    lines = (ROOT / f"{script}.py").read_text().splitlines()
    assert in_order(lines, ["class Args:", "# ALGO LOGIC: networks", "class Actor(",
                            'if __name__ == "__main__":', "# TRY NOT TO MODIFY: the command line",
                            "# ALGO LOGIC: an update round", "y_i, Eq. (7)", "Eq. (6)", "Eq. (9)",
                            "soft target update", "# TRY NOT TO MODIFY: save what was learned"])


def test_maddpg_shows_ddpg_before_its_plumbing():
    """A reader of maddpg.py meets the actor and the critic before the command line, and the update
    round's equations before the checkpoint is written: the lesson first, then what runs it."""
    lines = (ROOT / "maddpg.py").read_text().splitlines()
    assert in_order(lines, ["class Actor(", "class Critic(", "training_run.parse_args("])
    assert in_order(lines, ["Eq. (7)", "Eq. (8)", "Eq. (9)", "run.save("])


@pytest.mark.parametrize("script", [a for a in ALGORITHMS if a != "maddpg"])
def test_shared_blocks_are_identical_to_maddpg(script):
    reference, variant = shared_blocks("maddpg"), shared_blocks(script)
    assert [t for t, _ in variant] == [
        t for t, _ in reference
    ], "shared blocks added, removed or reordered"
    for (title, text), (_, other) in zip(reference, variant):
        assert other == text, f"'# TRY NOT TO MODIFY: {title}' differs from maddpg.py"


@pytest.mark.skipif(shutil.which("diff") is None, reason="needs the diff command")
@pytest.mark.parametrize("pair", DIFF_BUDGETS, ids="-".join)
def test_diff_between_variants_stays_within_budget(pair):
    if not all(name in ALGORITHMS for name in pair):
        pytest.skip(f"{' or '.join(pair)} not written yet")
    assert changed_lines(*pair) <= DIFF_BUDGETS[pair]

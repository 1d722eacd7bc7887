"""The four scripts stay a lesson in diffs: shared blocks identical, each diff within its budget."""

import re
import shutil

import pytest

from conftest import ALGORITHMS, ROOT, changed_lines

MARKER = re.compile(r"^\s*# (TRY NOT TO MODIFY|ALGO LOGIC):(.*)$")
DIFF_BUDGETS = {
    ("maddpg", "rmaddpg"): 105,
    ("maddpg", "graph_maddpg"): 135,
    ("graph_maddpg", "graph_transformer_maddpg"): 185,
}
"""changed lines (`diff a.py b.py | grep -c '^[<>]'`) each pair may use at 100 columns"""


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


@pytest.mark.parametrize("script", ALGORITHMS)
def test_the_algorithm_comes_before_its_plumbing(script):
    """Args, then the networks, then the command line and checkpoints, then the training loop; at
    most 490 lines (480 until --init-from took 13 lines of the shared blocks)."""
    lines = (ROOT / f"{script}.py").read_text().splitlines()
    order = [
        "class Args:",
        "# ALGO LOGIC: networks",
        "# TRY NOT TO MODIFY: the command line",
        'if __name__ == "__main__":',
    ]
    found = [next(i for i, line in enumerate(lines) if line.startswith(mark)) for mark in order]
    assert found == sorted(found) and len(lines) <= 490


def test_maddpg_shows_ddpg_early():
    """The networks start before line 100 and the critic target, Eq. (7), before line 342 (330
    until --init-from and its resume took 13 lines of the shared blocks)."""
    lines = (ROOT / "maddpg.py").read_text().splitlines()
    assert len(lines) <= 400
    assert lines.index("# ALGO LOGIC: networks") < 99
    assert (
        next(i for i, line in enumerate(lines) if "Eq. (7)" in line and "td_target" in line) < 341
    )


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

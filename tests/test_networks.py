"""The trained networks in results/networks/: what each file holds, and that each one evaluated
again scores what its run's record in results/runs.json says."""

import contextlib
import io
import json
import os

import pytest
import torch

import training_run

from benchmarking import rows
from conftest import ROOT, only_run_dir, read_json, run_in_process

NETWORKS = ROOT / "results" / "networks"
SAME_SCORE = 0.02
"""how far a score evaluated again may be from its record: on the developers' machine it is the
record to the last digit; another CPU's floats move a trajectory a little (docs/lab-answers.md)"""


def network(run):
    return NETWORKS / f"{rows.run_name(*run)}.pt"


def test_each_trained_network_holds_its_actor_and_args_only():
    """A small file to commit: the actor's weights and what --eval-only reads, no critic and no
    optimizer; its Args are its record's (but for where it wrote, which a checkpoint never
    gives, and fields added since, which its script read at their old values)."""
    records = read_json(ROOT / "results" / "runs.json")
    for run in rows.TRAINED_NETWORKS:
        saved = torch.load(network(run), map_location="cpu", weights_only=True)
        assert set(saved) == {"variant", "args", "trained_for", "actor"}, run
        assert not set(saved["args"]) & set(training_run.RUN_FIELDS), run  # no path in it
        assert saved["variant"] == rows.VARIANTS[run[0]][0]
        recorded = records[rows.run_name(*run)]["args"]
        fields = [k for k in recorded if k not in training_run.RUN_FIELDS]
        as_json = json.loads(json.dumps([saved["args"][k] for k in fields]))  # tuples: lists
        assert as_json == [recorded[k] for k in fields], run
        assert os.path.getsize(network(run)) < 1_000_000


@pytest.mark.parametrize("run", rows.TRAINED_NETWORKS, ids=lambda run: rows.run_name(*run))
def test_a_trained_network_evaluated_again_scores_its_record(run, tmp_path):
    """--eval-only of the file at the UAV count it trained on: the record's score and success."""
    recorded = read_json(ROOT / "results" / "runs.json")[rows.run_name(*run)]["eval"]
    script = rows.VARIANTS[run[0]][0]
    with contextlib.redirect_stdout(io.StringIO()):
        assert run_in_process(script, "--eval-only", "--checkpoint", str(network(run)),
                              "--no-capture-gif", "--eval-num-agents",
                              "--output-dir", str(tmp_path)) == 0
    again = read_json(os.path.join(only_run_dir(tmp_path), "eval.json"))
    assert again["num_agents"] == recorded["num_agents"] == run[1]
    assert again["normalized_score"] == pytest.approx(recorded["normalized_score"],
                                                      abs=SAME_SCORE)
    assert again["success_rate"] == pytest.approx(recorded["success_rate"], abs=SAME_SCORE)

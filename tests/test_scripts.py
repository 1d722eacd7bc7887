"""What every algorithm script promises its user: outputs, determinism, --eval-only, clear errors,
Ctrl-C safety."""

import ast
import contextlib
import csv
import dataclasses
import functools
import io
import json
import math
import os
import re
import runpy
import shlex
import signal
import subprocess
import sys
import time

import cffi
import numpy as np
import PIL.Image
import pytest
import torch

from conftest import (ALGORITHMS, ROOT, TINY, only_run_dir, read_json, run_for_globals,
                      run_in_process, run_subprocess, run_watching_the_critic_steps)
import training_run
from env_wargame import WargameEnv

EVAL_KEYS = {"num_agents", "episodes", "return_per_agent", "team_return", "normalized_score",
             "success_rate", "steps_to_goal_mean", "steps_to_goal_std", "collisions", "detections",
             "target_gap_at_end", "speed_at_end", "coverage_at_end", "coverage_mean",
             "uncovered_gap_median", "decision_ms"}


def read_progress(run_dir):
    with open(os.path.join(run_dir, "progress.csv")) as f:
        return list(csv.DictReader(f))


def test_smoke_run_in_a_subprocess_makes_update_rounds(algorithm, tmp_path):
    done = run_subprocess(algorithm, *TINY, "--output-dir", str(tmp_path), timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    run_dir = only_run_dir(tmp_path)
    for name in ("args.json", "progress.csv", "learning_curve.png", "model.pt", "eval.json",
                 "trajectory.png"):
        assert os.path.isfile(os.path.join(run_dir, name)), name
    rows = read_progress(run_dir)
    assert int(rows[-1]["episode"]) == 32 and int(rows[-1]["global_step"]) == 32 * 25
    losses = [float(r["critic_loss"]) for r in rows if r["critic_loss"] != "nan"]
    assert losses and all(math.isfinite(loss) for loss in losses)  # updates ran, stayed finite
    assert int(re.search(r"(\d+) update rounds", done.stdout).group(1)) > 0
    evaluation = read_json(os.path.join(run_dir, "eval.json"))
    assert EVAL_KEYS <= set(evaluation)
    assert evaluation["episodes"] == 4 and len(evaluation["return_per_agent"]) == 3
    assert evaluation["decision_ms"] > 0


def field_docstrings(script):
    """Each Args field and the docstring under it, read from the script's syntax tree."""
    tree = ast.parse((ROOT / f"{script}.py").read_text())
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args").body
    docs = {}
    for field, doc in zip(body, body[1:]):
        if isinstance(field, ast.AnnAssign):
            assert isinstance(doc, ast.Expr) and isinstance(doc.value.value, str), field.target.id
            docs[field.target.id] = doc.value.value
    return docs


def test_help_lists_every_field_with_its_docstring(algorithm, capsys):
    docs = field_docstrings(algorithm)
    assert run_in_process(algorithm, "--help") == 0  # a literal % in a docstring would break it
    text = "".join(capsys.readouterr().out.split())  # argparse rewraps the lines
    args = runpy.run_path(str(ROOT / f"{algorithm}.py"), run_name="definitions")["Args"]
    assert docs.keys() == {f.name for f in dataclasses.fields(args)}
    for name, doc in docs.items():
        assert f"--{name.replace('_', '-')}" in text and "".join(doc.split()) in text, name


def test_checkpoint_holds_state_dicts_and_args(algorithm, trained_run):
    saved = torch.load(os.path.join(trained_run(algorithm), "model.pt"), weights_only=True)
    assert saved["variant"] == algorithm
    assert saved["args"]["total_episodes"] == 32
    assert {"actor", "critic", "target_actor", "target_critic"} <= set(saved)


def test_the_actor_and_the_targets_move_every_policy_delay_th_round(algorithm, trained_run):
    """TD3's delayed policy update: the critic steps every round, the actor (and the soft update of
    both targets) in rounds 0, 2, 4, ... only, so its Adam has counted half the rounds, rounded
    up."""
    saved = torch.load(os.path.join(trained_run(algorithm), "model.pt"), weights_only=True)
    rounds, delay = saved["trained_for"][2], saved["args"]["policy_delay"]
    assert rounds > 2 and delay == 2
    for optimizer, steps in [("critic_optimizer", rounds), ("actor_optimizer", -(-rounds // 2))]:
        assert {float(s["step"]) for s in saved[optimizer]["state"].values()} == {steps}, optimizer


def test_same_seed_same_progress(algorithm, trained_run, tmp_path):
    assert run_in_process(algorithm, *TINY, "--output-dir", str(tmp_path)) == 0
    first, second = read_progress(trained_run(algorithm)), read_progress(only_run_dir(tmp_path))
    clock = {"sps", "wall_time"}
    def learned(rows):
        return [{k: v for k, v in row.items() if k not in clock} for row in rows]

    assert learned(first) == learned(second)


def test_eval_only_reproduces_the_training_evaluation(algorithm, trained_run, tmp_path):
    run_dir = trained_run(algorithm)
    code = run_in_process(algorithm, "--eval-only", "--checkpoint",
                          os.path.join(run_dir, "model.pt"), "--output-dir", str(tmp_path))
    assert code == 0
    again = read_json(os.path.join(only_run_dir(tmp_path), "eval.json"))
    original = read_json(os.path.join(run_dir, "eval.json"))
    for key in ("team_return", "normalized_score", "success_rate", "return_per_agent",
                "collisions"):
        assert again[key] == original[key], key
    # nothing was trained
    assert not os.path.exists(os.path.join(only_run_dir(tmp_path), "progress.csv"))


def test_a_checkpoint_older_than_the_world_options_evaluates_on_its_world(algorithm, tmp_path):
    """A model.pt written before the world's options (reward, share_covered, target_report_every)
    existed was trained on Eq. (10) without shared covering: --eval-only takes that world, not
    today's."""
    trained = tmp_path / "trained"
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process(algorithm, *TINY, "--reward", "eq10", "--no-share-covered",
                              "--output-dir", str(trained)) == 0
    run_dir = only_run_dir(trained)
    checkpoint = torch.load(os.path.join(run_dir, "model.pt"), weights_only=True)
    for name in training_run.WORLD_BEFORE_ITS_OPTIONS:
        checkpoint["args"].pop(name, None)  # those of the script's Args
    torch.save(checkpoint, tmp_path / "old.pt")
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process(algorithm, "--eval-only", "--checkpoint", str(tmp_path / "old.pt"),
                              "--output-dir", str(tmp_path / "eval")) == 0
    again = read_json(os.path.join(only_run_dir(tmp_path / "eval"), "eval.json"))
    assert again["team_return"] == read_json(os.path.join(run_dir, "eval.json"))["team_return"]
    assert read_json(os.path.join(only_run_dir(tmp_path / "eval"), "args.json"))["reward"] == "eq10"


def test_target_reports_reach_the_buffer_and_the_evaluation(algorithm, tmp_path):
    """--target-report-every 4: the stored observations hold targets at steps 0, 4, 8, ... of each
    episode only, what the critics read holds them at every step, and the evaluation (kept in the
    checkpoint's args) sees that world too."""
    trained = tmp_path / "trained"
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        found = run_for_globals(algorithm, *TINY, "--target-report-every", "4", "--output-dir",
                                str(trained))
    args, filled = found["args"], found["buffer_filled"]
    step_in_episode = (np.arange(filled) // args.num_envs) % args.max_steps
    world = WargameEnv(**training_run.world_options(args))
    slots = slice(5, 5 + world.target_slot_dim * world.k_targets)  # the target slots
    seen, full = (found["buffer"][key][:filled] for key in ("obs", "critic_obs"))
    reported = step_in_episode % 4 == 0
    assert (seen[~reported][..., slots] == 0).all()
    assert (seen[reported][..., slots] != 0).any(axis=(1, 2)).all()
    assert (full[..., slots] != 0).any(axis=(1, 2)).all()
    assert (full[reported] == seen[reported]).all()
    rest = np.ones(seen.shape[-1], dtype=bool)
    rest[slots] = False
    assert (full[..., rest] == seen[..., rest]).all()
    model, scores = os.path.join(only_run_dir(trained), "model.pt"), []
    for flags in ([], ["--target-report-every", "1"]):
        out = tmp_path / f"eval{len(flags)}"
        with contextlib.redirect_stdout(open(os.devnull, "w")):
            assert run_in_process(algorithm, "--eval-only", "--checkpoint", model, *flags,
                                  "--output-dir", str(out)) == 0
        scores.append(read_json(os.path.join(only_run_dir(out), "eval.json"))["team_return"])
    trained_score = read_json(os.path.join(only_run_dir(trained), "eval.json"))["team_return"]
    assert scores[0] == trained_score != scores[1]


@pytest.mark.parametrize("flags, world", [
    ([], {}), (["--no-share-covered"], {"share_covered": False})])
def test_the_world_flags_set_the_width_of_the_stored_observations(algorithm, flags, world,
                                                                  tmp_path):
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        found = run_for_globals(algorithm, *TINY, *flags, "--output-dir", str(tmp_path))
    assert found["buffer"]["obs"].shape[-1] == WargameEnv(**world).obs_dim
    saved = read_json(os.path.join(only_run_dir(tmp_path), "args.json"))
    assert {name: saved[name] for name in world} == world


@pytest.mark.parametrize("script", [a for a in ALGORITHMS if a.startswith("graph")])
def test_zero_shot_evaluation_round_trip(script, trained_run, tmp_path):
    checkpoint = os.path.join(trained_run(script), "model.pt")
    code = run_in_process(script, "--eval-only", "--checkpoint", checkpoint, "--eval-num-agents",
                          "6", "9", "--output-dir", str(tmp_path))
    assert code == 0
    evaluation = read_json(os.path.join(only_run_dir(tmp_path), "eval.json"))
    assert evaluation["num_agents"] == 3 and set(evaluation["by_num_agents"]) == {"6", "9"}
    for n, block in evaluation["by_num_agents"].items():
        assert block["num_agents"] == int(n) and len(block["return_per_agent"]) == int(n)
        assert EVAL_KEYS <= set(block)


def fake_checkpoint(path, variant, num_agents=3):
    torch.save({"variant": variant, "args": {"num_agents": num_agents}, "trained_for": (0, 0, 0)},
               path)
    return str(path)


def checkpoint_with(tmp_path, **changes):
    """A checkpoint of maddpg.py that is well formed but for `changes` (None removes a key)."""
    state = {"variant": "maddpg", "args": {"num_agents": 3}, "trained_for": (0, 0, 0)}
    for key, value in changes.items():
        in_args = key in ("num_agents", "seed", "hidden_dim", "max_steps")
        target = state["args"] if in_args else state
        target.pop(key) if value is None else target.update({key: value})
    torch.save(state, tmp_path / "given.pt")
    return str(tmp_path / "given.pt")


BAD_INPUT = [  # (flags, with {tmp} and {given} filled in, what the sentence says)
    ("--total-episodes 0", "--total-episodes must be a positive integer, got 0"),
    ("--num-agents -2", "--num-agents must be an integer in [1, 64], got -2"),
    ("--batch-size 4096 --buffer-size 1000", "must be in that order"),
    ("--learning-starts 10 --batch-size 64", "must be in that order"),
    ("--learning-starts 5000 --buffer-size 4000", "must be in that order"),
    ("--tau 0", "--tau must be in (0, 1], got 0.0"),
    ("--gamma 1.5", "--gamma must be in [0, 1], got 1.5"),
    ("--noise-decay-fraction 0", "--noise-decay-fraction must be in (0, 1], got 0.0"),
    ("--no-such-flag", "unrecognized arguments: --no-such-flag"),
    ("--num-envs many", "invalid int value: 'many'"),
    ("--eval-only", "--eval-only needs --checkpoint PATH"),
    ("--eval-only --checkpoint missing.pt", "checkpoint missing.pt does not exist"),
    ("--seed -1", "--seed must be an integer in [0, 2**32), got -1"),
    ("--seed 18446744073709551616", "--seed must be an integer in [0, 2**32)"),
    ("--actor-lr inf", "--actor-lr must be a finite non-negative number, got inf"),
    ("--max-grad-norm 0", "--max-grad-norm must be a finite positive number, got 0.0"),
    ("--critic-lr nan", "--critic-lr must be a finite non-negative number, got nan"),
    ("--exp-name ../../x", "--exp-name must be a plain folder name"),
    ("--exp-name a/b", "--exp-name must be a plain folder name"),
    ("--exp-name ..", "--exp-name must be a plain folder name"),
    ("--reward points", "--reward must be one of eq10, coverage, matching, got 'points'"),
    ("--buffer-size 1000000000000", "--buffer-size 1000000000000 needs 1,523,643.7 GiB of memory"),
    ("--output-dir {tmp}/a-file", "--output-dir {tmp}/a-file cannot hold a run folder"),
    ("--output-dir {tmp}/a-file/runs", "--output-dir {tmp}/a-file/runs cannot hold a run folder"),
    ("--init-from {given:num_agents=3.0}", "--num-agents must be an integer in [1, 64], got 3.0 "
     "(the value in"),
    ("--init-from {given:num_agents='3'}", "--num-agents must be an integer in [1, 64], got '3'"),
    ("--eval-only --checkpoint {given:seed=-4}", "--seed must be an integer in [0, 2**32), got -4"),
    ("--init-from {given:trained_for=None}", "is not a checkpoint written by these scripts"),
    ("--init-from {given:trained_for=(1, 2)}", "is not a checkpoint written by these scripts"),
    ("--checkpoint {given:seed=1}", "--checkpoint is read by --eval-only only"),
    ("--eval-only --checkpoint {given:seed=1} --init-from /nonexistent.pt",
     "--eval-only trains nothing, so it takes no --init-from"),
    ("--init-from {given:hidden_dim=64} --hidden-dim 32",
     "--hidden-dim 32 differs from the 64 that the networks in"),
    ("--exp-name " + "x" * 300, "--exp-name must be a plain folder name (at most 200"),
    ("--num-envs 1000000", "--num-envs must be an integer in [1, 4096], got 1000000"),
    ("--eval-episodes 5000", "--eval-episodes must be an integer in [1, 4096], got 5000"),
    ("--hidden-dim 1000000", "--hidden-dim must be an integer in [1, 512], got 1000000"),
    ("--threads 100000", "--threads must be an integer in [1, "),
    ("--num-agents 1000000000", "--num-agents must be an integer in [1, 64], got 1000000000"),
    ("--eval-max-steps 1000000000000", "--eval-max-steps must be an integer in [1, 10000]"),
    ("--max-steps 1000000000000", "--max-steps must be an integer in [1, 10000]"),
    ("--eval-only --checkpoint {given:max_steps=10**12}", "--max-steps must be an integer in [1, "
     "10000], got 1000000000000 (the value in"),
    ("--eval-only --checkpoint {tmp}/gone/model.pt", "does not exist (only the .tmp that a save "
     "killed midway leaves, which holds no model)"),
]


@pytest.mark.parametrize("flags, message", BAD_INPUT, ids=[flags for flags, _ in BAD_INPUT])
def test_bad_input_ends_in_one_sentence_and_writes_nothing(flags, message, tmp_path, capsys):
    """The command line and the run folder are shared blocks (tests/test_variants.py): maddpg.py
    stands for all four. Every refusal comes before a run folder is made."""
    (tmp_path / "a-file").write_text("not a folder")
    (tmp_path / "gone").mkdir()
    (tmp_path / "gone" / "model.pt.tmp").write_bytes(b"")  # what a SIGKILL in the save leaves
    out = tmp_path / "out"

    def given(match):
        key, value = match.group(1).split("=")
        return checkpoint_with(tmp_path, **{key: eval(value)})

    flags = re.sub(r"\{given:([^}]*)\}", given, flags).replace("{tmp}", str(tmp_path))
    before = sorted(os.listdir(tmp_path))
    if "--output-dir" not in flags:
        flags += f" --output-dir {out}"
    assert run_in_process("maddpg", *flags.split()) == 2
    err = capsys.readouterr().err
    assert message.replace("{tmp}", str(tmp_path)) in err, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == before  # no output folder, no run folder
    assert (tmp_path / "a-file").read_text() == "not a folder"


def test_two_runs_of_one_name_in_one_second_get_two_folders(tmp_path, monkeypatch):
    """A Slurm array can start two runs of the same --exp-name and seed in the same second: each
    gets a folder of its own (the shared block makes it with training_run.make_folder), both inside
    --output-dir, each with its own args.json."""
    monkeypatch.setattr(training_run.time, "time", lambda: 1_800_000_000.0)
    first, second = (training_run.make_folder(str(tmp_path / "runs"), "maddpg", 1, {"run": run})
                     for run in (1, 2))
    assert [os.path.basename(first), os.path.basename(second)] == ["maddpg__1__1800000000",
                                                                   "maddpg__1__1800000000__2"]
    assert [read_json(os.path.join(f, "args.json"))["run"] for f in (first, second)] == [1, 2]
    assert all(os.path.dirname(f) == str(tmp_path / "runs") for f in (first, second))
    with pytest.raises(OSError):  # a name the file system refuses: no folder left behind
        training_run.make_folder(str(tmp_path / "new" / "runs"), "x" * 300, 1, {})
    assert not (tmp_path / "new").exists()


def test_a_diverging_run_stops_with_one_sentence_and_keeps_its_log(tmp_path):
    """A learning rate that blows the networks up: the run stops at the episode where a loss or an
    action went non-finite, says so with the update round, keeps progress.csv and the curve up to
    there, and writes no model.pt of NaN weights."""
    flags = [*TINY, "--total-episodes", "64", "--learning-starts", "800", "--actor-lr", "1e30",
             "--critic-lr", "1e30", "--output-dir", str(tmp_path)]
    done = run_subprocess("graph_transformer_maddpg", *flags)
    sentences = [line for line in re.split(r"[\r\n]", done.stderr)
                 if line.strip() and not line.startswith("graph_transformer_maddpg: ")]  # the bar
    assert done.returncode == 2 and len(sentences) == 1 and "Traceback" not in done.stderr
    assert re.search(r"training diverged by update round \d+ \(a non-finite loss or action\)",
                     sentences[0])
    run_dir = only_run_dir(tmp_path)
    assert {"progress.csv", "learning_curve.png"} <= set(os.listdir(run_dir))
    assert not os.path.exists(os.path.join(run_dir, "model.pt"))
    rows = read_progress(run_dir)
    assert len(rows) == 2 and f"up to episode {rows[-1]['episode']}" in sentences[0]


def test_checkpoint_of_another_variant_is_refused(algorithm, tmp_path, capsys):
    other = "graph_maddpg" if algorithm != "graph_maddpg" else "maddpg"
    path = fake_checkpoint(tmp_path / "other.pt", other)
    flags = ["--eval-only", "--checkpoint", path, "--output-dir", str(tmp_path / "o")]
    assert run_in_process(algorithm, *flags) == 2
    assert f"was trained by {other}.py, not {algorithm}.py" in capsys.readouterr().err


def test_unreadable_checkpoint_is_refused(tmp_path, capsys):
    path = tmp_path / "broken.pt"
    path.write_bytes(b"not a checkpoint")
    flags = ["--eval-only", "--checkpoint", str(path), "--output-dir", str(tmp_path)]
    assert run_in_process("maddpg", *flags) == 2
    assert "cannot read checkpoint" in capsys.readouterr().err


class RunsACommand:
    """A pickle that runs a shell command when it is loaded with weights_only=False."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("load", [["--eval-only", "--checkpoint"], ["--init-from"]])
@pytest.mark.parametrize("contents", ["code", "no args"])
def test_a_checkpoint_that_carries_code_or_lacks_a_field_is_refused(
    contents, load, tmp_path, capsys
):
    """The loading block is shared (tests/test_variants.py), so maddpg.py stands for all four
    scripts."""
    marker, path = tmp_path / "the command ran", tmp_path / "evil.pt"
    payload = {"variant": "maddpg", "args": {"num_agents": 3, "x": RunsACommand(marker)}}
    torch.save(payload if contents == "code" else {"variant": "maddpg"}, path)
    assert run_in_process("maddpg", *load, str(path), "--output-dir", str(tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert not marker.exists() and "Traceback" not in err and len(err.strip().splitlines()) == 1
    expected = "cannot read checkpoint" if contents == "code" else "is not a checkpoint written by"
    assert expected in err


def test_init_from_a_run_of_the_same_n_resumes_it(algorithm, trained_run, tmp_path, capsys):
    """Its optimizers, episode, step and round counts and noise schedule go on where the checkpoint
    stopped (after Ctrl-C or a cluster's SIGTERM); its arguments are the defaults, and only the
    replay buffer refills. As at the scripts' default schedule, the first resumed episodes make no
    update round while it does (learning starts at 1,200 transitions, 3 batches of episodes), and
    progress.csv goes on from the checkpoint's rows, none lost or doubled."""
    first_dir = trained_run(algorithm)
    first = torch.load(os.path.join(first_dir, "model.pt"), weights_only=True)
    flags = ["--init-from", os.path.join(first_dir, "model.pt"), "--total-episodes", "96",
             "--learning-starts", "1200", "--output-dir", str(tmp_path)]
    assert run_in_process(algorithm, *flags) == 0
    assert "episode 32: the replay buffer refills first" in capsys.readouterr().out
    run_dir = only_run_dir(tmp_path)
    rows, earlier = read_progress(run_dir), read_progress(first_dir)
    assert [int(row["episode"]) for row in rows] == [16, 32, 48, 64, 80, 96]
    assert rows[:2] == earlier
    assert [r["critic_loss"] for r in rows[2:4]] == ["nan", "nan"]  # refilling, no round yet
    assert float(rows[2]["wall_time"]) > float(earlier[-1]["wall_time"])
    resumed = torch.load(os.path.join(run_dir, "model.pt"), weights_only=True)
    episodes, steps, rounds = resumed["trained_for"]
    assert (episodes, steps) == (96, 2400) and rounds > first["trained_for"][2] > 0
    adam_steps = [state["step"] for state in resumed["critic_optimizer"]["state"].values()]
    assert all(step == rounds for step in adam_steps)  # Adam's moments went on too
    assert read_json(os.path.join(run_dir, "args.json"))["buffer_size"] == 2000  # TINY's, kept


def test_a_checkpoints_run_fields_are_not_arguments_of_the_next_run(trained_run, tmp_path):
    """A model.pt whose args say --eval-only of another checkpoint into another folder under
    another name: --init-from it trains, into the folder typed, under the script's own name."""
    state = torch.load(os.path.join(trained_run("maddpg"), "model.pt"), weights_only=True)
    elsewhere = tmp_path / "elsewhere"
    state["args"] |= {"eval_only": True, "checkpoint": "", "init_from": "/gone.pt",
                      "output_dir": str(elsewhere), "exp_name": "someone_else"}
    torch.save(state, tmp_path / "odd.pt")
    flags = ["--init-from", str(tmp_path / "odd.pt"), "--total-episodes", "48", "--output-dir",
             str(tmp_path / "out")]
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process("maddpg", *flags) == 0
    run_dir = only_run_dir(tmp_path / "out")
    assert os.path.basename(run_dir).startswith("maddpg__1__") and not elsewhere.exists()
    assert [int(row["episode"]) for row in read_progress(run_dir)][-1] == 48
    assert read_json(os.path.join(run_dir, "args.json"))["init_from"] == str(tmp_path / "odd.pt")


def broken(state, case):
    """A trained checkpoint broken in one of the ways that once ended in a traceback."""
    if case == "optimizer groups":
        groups = state["actor_optimizer"]["param_groups"]
        state["actor_optimizer"]["param_groups"] = groups + groups
    elif case == "a string for a network":
        state["actor"] = "x"
    elif case == "Adam's moments of another shape":
        moments = next(iter(state["actor_optimizer"]["state"].values()))
        moments["exp_avg"] = torch.zeros(7)
    elif case == "parameter ids reversed":
        group = state["critic_optimizer"]["param_groups"][0]
        group["params"] = group["params"][::-1]
    elif case in ("init_from a tensor", "init_from bytes"):
        state["args"]["init_from"] = torch.zeros(2) if case.endswith("tensor") else b"model.pt"
    else:  # NaN weights, as a diverged run of an older version could save them
        state["actor"] = {k: torch.full_like(v, float("nan")) for k, v in state["actor"].items()}
    return state


LOADS = (["--eval-only", "--checkpoint"], ["--init-from"])
"""the two ways a script reads a checkpoint: --eval-only reads its actor alone"""
BROKEN = ["optimizer groups", "a string for a network", "NaN weights",
          "Adam's moments of another shape", "parameter ids reversed", "init_from a tensor",
          "init_from bytes"]
READ_TO_TRAIN = {"optimizer groups", "Adam's moments of another shape", "parameter ids reversed"}
"""what only a training run reads of a checkpoint: its optimizers"""


@pytest.mark.parametrize("case, load", [(case, load) for case in BROKEN for load in LOADS
                                        if load == LOADS[1] or case not in READ_TO_TRAIN])
def test_a_broken_checkpoint_is_refused_in_one_sentence(case, load, algorithm, trained_run,
                                                        tmp_path, capsys):
    """Before any run folder is made, also where torch would load it and the first step (or the
    eval.json) fail: every script, as each builds its own optimizers."""
    state = torch.load(os.path.join(trained_run(algorithm), "model.pt"), weights_only=True)
    capsys.readouterr()  # the trained run's bar
    torch.save(broken(state, case), tmp_path / "broken.pt")
    flags = [*load, str(tmp_path / "broken.pt"), "--output-dir", str(tmp_path / "out"),
             "--policy-delay", "1"]
    assert run_in_process(algorithm, *flags) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert str(tmp_path / "broken.pt") in err and not (tmp_path / "out").exists()


def test_eval_only_reads_the_actor_alone(algorithm, trained_run, tmp_path):
    """--eval-only needs the actor and the Args it was built with (results/networks/ holds such
    files): a checkpoint of those alone, and one whose optimizers are broken, both evaluate."""
    state = torch.load(os.path.join(trained_run(algorithm), "model.pt"), weights_only=True)
    torch.save({k: state[k] for k in ("variant", "args", "trained_for", "actor")},
               tmp_path / "actor.pt")
    torch.save(broken(state, "optimizer groups"), tmp_path / "broken.pt")
    for name in ("actor.pt", "broken.pt"):
        with contextlib.redirect_stdout(io.StringIO()):
            assert run_in_process(algorithm, "--eval-only", "--checkpoint", str(tmp_path / name),
                                  "--output-dir", str(tmp_path / name[:-3])) == 0
        assert read_json(os.path.join(only_run_dir(tmp_path / name[:-3]), "eval.json"))


def test_init_from_refuses_another_attention_layout(trained_run, tmp_path, capsys):
    """--heads 2 would load the same tensor shapes as 4 heads and read them as other heads."""
    origin = os.path.join(trained_run("graph_transformer_maddpg"), "model.pt")
    flags = ["--init-from", origin, "--heads", "2", "--output-dir", str(tmp_path / "out")]
    assert run_in_process("graph_transformer_maddpg", *flags) == 2
    assert "--heads 2 differs from the 4 that the networks in" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_every_json_a_run_writes_parses_strictly(tmp_path):
    """--eval-max-steps 1 leaves one decision to time: eval.json still holds a number, and no JSON
    the run writes holds NaN."""
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process("maddpg", *TINY, "--eval-max-steps", "1", "--output-dir",
                              str(tmp_path)) == 0

    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")

    for name in ("args.json", "eval.json"):
        with open(os.path.join(only_run_dir(tmp_path), name)) as f:
            value = json.loads(f.read(), parse_constant=refuse)
    assert value["decision_ms"] > 0


def test_a_file_is_written_whole_over_a_stale_tmp(tmp_path):
    """A .tmp that a killed save left is overwritten by the next save and gone after it; a write
    that fails leaves the old file as it was and no .tmp."""
    path = str(tmp_path / "model.pt")
    (tmp_path / "model.pt.tmp").write_text("half a checkpoint")
    training_run.write_json(path, {"saved": 1})
    assert read_json(path) == {"saved": 1} and os.listdir(tmp_path) == ["model.pt"]

    def fails(tmp):
        with open(tmp, "w") as f:
            f.write("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        training_run.write_atomically(path, fails)
    assert read_json(path) == {"saved": 1} and os.listdir(tmp_path) == ["model.pt"]


@pytest.mark.parametrize("script", ["graph_maddpg", "graph_transformer_maddpg"])
def test_init_from_another_n_starts_from_the_networks(script, trained_run, tmp_path):
    """A size-agnostic network trained on 3 UAVs goes on learning on 6: the weights come over, the
    count starts again, and args.json and eval.json say where the run started from."""
    origin = os.path.join(trained_run(script), "model.pt")
    flags = ["--init-from", origin, "--num-agents", "6", "--total-episodes", "16", "--actor-lr",
             "5e-4"]
    no_updates = ["--learning-starts", "2000"]  # so the saved networks are the loaded ones
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process(script, *flags, *no_updates, "--output-dir", str(tmp_path)) == 0
    run_dir = only_run_dir(tmp_path)
    before = torch.load(origin, weights_only=True)
    after = torch.load(os.path.join(run_dir, "model.pt"), weights_only=True)
    assert tuple(after["trained_for"]) == (16, 400, 0)  # 16 episodes of 25 steps, no update round
    for name, tensor in before["actor"].items():
        assert torch.equal(tensor, after["actor"][name]), name
    assert after["actor_optimizer"]["param_groups"][0]["lr"] == 5e-4  # the rate typed wins
    for name in ("args.json", "eval.json"):
        assert read_json(os.path.join(run_dir, name))["init_from"] == origin


def test_maddpg_refuses_a_checkpoint_of_another_n(trained_run, tmp_path, capsys):
    origin = os.path.join(trained_run("maddpg"), "model.pt")
    flags = ["--init-from", origin, "--num-agents", "6", "--output-dir", str(tmp_path)]
    assert run_in_process("maddpg", *flags) == 2
    err = capsys.readouterr().err
    assert "trained with 3 UAVs" in err and len(err.strip().splitlines()) == 1


def stop_training(algorithm, tmp_path, stop, **popen):
    """Start a long training, send `stop` once it has logged a few episodes; check that it saved,
    exited 130 and printed the command that evaluates it (quoted: the folder has a space)."""
    tmp_path = tmp_path / "my runs"
    tmp_path.mkdir()
    flags = [*TINY, "--total-episodes", "100000", "--output-dir", str(tmp_path)]
    process = subprocess.Popen([sys.executable, str(ROOT / f"{algorithm}.py"), *flags], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
    deadline = time.time() + 120
    # wait until training has logged a few episodes and made update rounds
    while time.time() < deadline:
        logs = [os.path.join(tmp_path, run, "progress.csv") for run in os.listdir(tmp_path)]
        if logs and os.path.exists(logs[0]) and len(read_progress(os.path.dirname(logs[0]))) >= 5:
            break
        time.sleep(0.2)
    process.send_signal(stop)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, (stdout[-1000:], stderr[-2000:])
    run_dir = only_run_dir(tmp_path)
    for name in ("model.pt", "progress.csv", "learning_curve.png"):
        assert os.path.isfile(os.path.join(run_dir, name)), name
    assert len(read_progress(run_dir)) >= 5
    assert f"saved in {run_dir}" in stdout and "Traceback" not in stderr
    hint = shlex.split(stdout.strip().splitlines()[-1])
    assert hint[-2:] == ["--checkpoint", os.path.join(run_dir, "model.pt")]


def test_ctrl_c_saves_checkpoint_csv_and_plot(tmp_path):
    """The stop is handled by training_run.RunLog and a shared block: one recurrent script stands
    for all four."""
    stop_training("graph_transformer_maddpg", tmp_path, signal.SIGINT)


def test_evaluation_draws_every_uav_count_and_animates_the_first(tmp_path):
    flags = [*TINY, "--capture-gif", "--eval-num-agents", "6", "9", "--output-dir", str(tmp_path)]
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process("graph_maddpg", *flags) == 0
    pictures = {"trajectory.png", "trajectory.gif", "trajectory_N6.png", "trajectory_N9.png"}
    assert pictures <= set(os.listdir(only_run_dir(tmp_path)))


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_kill_and_ctrl_c_of_a_background_run_save_too(stop, tmp_path):
    """`python maddpg.py &` in a script starts it with SIGINT ignored; `kill` and Slurm's time limit
    send SIGTERM. One script is enough: the block that handles them is the same in all four
    (tests/test_variants.py).
    """

    def ignore_sigint():  # what `&` does
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    stop_training("maddpg", tmp_path, stop, preexec_fn=ignore_sigint)


def test_a_signal_that_lands_inside_a_pymunk_callback_still_stops_training(tmp_path, monkeypatch):
    """cffi swallows an exception raised inside a C callback, such as pymunk freeing the old space
    at each reset, so a handler that raised KeyboardInterrupt there would let the run go on. Here
    the signal lands there on purpose, on the third reset."""
    ffi, reset, resets = cffi.FFI(), WargameEnv.reset, []

    def reset_with_a_signal_inside_a_callback(self, *args, **kwargs):
        resets.append(self)
        if len(resets) == 3:
            handle = ffi.gc(ffi.new("char[1]"), lambda _: signal.raise_signal(signal.SIGTERM))
            del handle  # frees it: the destructor runs inside cffi's callback, as pymunk's do
        assert len(resets) < 6, "the signal was lost: training went on"
        return reset(self, *args, **kwargs)

    monkeypatch.setattr(WargameEnv, "reset", reset_with_a_signal_inside_a_callback)
    flags = [*TINY, "--total-episodes", "100000", "--output-dir", str(tmp_path)]
    assert run_in_process("maddpg", *flags) == 130
    # it stopped before the third episode's first step, which is not logged
    assert len(resets) == 3 and len(read_progress(only_run_dir(tmp_path))) == 2
    # and gave the handlers back before it exited
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_a_signal_is_honoured_within_a_step(tmp_path, monkeypatch):
    """SIGTERM in the middle of an episode: the world takes no further step, the episode is not
    logged, and the model of every step so far is saved."""
    step, steps = WargameEnv.step, []

    def step_with_a_signal(self, actions):
        steps.append(self)
        if len(steps) == 30:  # the second episode's fifth step
            signal.raise_signal(signal.SIGTERM)
        return step(self, actions)

    monkeypatch.setattr(WargameEnv, "step", step_with_a_signal)
    flags = [*TINY, "--total-episodes", "100000", "--output-dir", str(tmp_path)]
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        assert run_in_process("maddpg", *flags) == 130
    run_dir = only_run_dir(tmp_path)
    assert len(steps) == 30 and len(read_progress(run_dir)) == 1
    saved = torch.load(os.path.join(run_dir, "model.pt"), weights_only=True)
    assert tuple(saved["trained_for"][:2]) == (16, 25 * 16)  # the logged episodes' steps only
    monkeypatch.setattr(WargameEnv, "step", step)
    flags = ["--init-from", os.path.join(run_dir, "model.pt"), "--total-episodes", "48",
             "--output-dir", str(tmp_path / "resumed")]
    with contextlib.redirect_stdout(io.StringIO()) as stdout:
        assert run_in_process("maddpg", *flags) == 0
    rows = read_progress(only_run_dir(tmp_path / "resumed"))
    assert [int(r["global_step"]) for r in rows] == [25 * int(r["episode"]) for r in rows]
    assert "48 episodes, 1200 env steps" in stdout.getvalue()


def test_a_second_signal_while_saving_loses_nothing(tmp_path, monkeypatch):
    """Ctrl-C twice in a row, the second while the model and the curve are written: both are
    written, the exit is 130 and no KeyboardInterrupt escapes (the signals are still only noted
    until then)."""
    reset, resets, plot = WargameEnv.reset, [], training_run.plot_progress

    def reset_with_a_signal(self, *args, **kwargs):
        resets.append(self)
        if len(resets) == 3:
            signal.raise_signal(signal.SIGINT)
        return reset(self, *args, **kwargs)

    def plot_after_a_second_signal(*args):
        signal.raise_signal(signal.SIGINT)
        return plot(*args)

    monkeypatch.setattr(WargameEnv, "reset", reset_with_a_signal)
    monkeypatch.setattr(training_run, "plot_progress", plot_after_a_second_signal)
    # Ctrl-C's usual meaning, as in a terminal (CI and `&` start with SIGINT ignored)
    handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    flags = [*TINY, "--total-episodes", "100000", "--output-dir", str(tmp_path)]
    try:
        with contextlib.redirect_stdout(open(os.devnull, "w")):
            assert run_in_process("maddpg", *flags) == 130
    except KeyboardInterrupt:
        pytest.fail("the second Ctrl-C escaped as a KeyboardInterrupt")
    finally:
        given_back = signal.signal(signal.SIGINT, handler)
    assert given_back is signal.default_int_handler
    run_dir = only_run_dir(tmp_path)
    assert {"model.pt", "learning_curve.png", "progress.csv"} <= set(os.listdir(run_dir))
    assert torch.load(os.path.join(run_dir, "model.pt"), weights_only=True)["trained_for"][0] == 32


def test_resume_at_every_round_count_modulo_the_policy_delay(algorithm, tmp_path):
    """The README's recovery, at the scripts' default --policy-delay: a run resumed from each of
    `policy_delay` consecutive round counts goes on. One update round per batch of episodes, so
    that a resumed run whose first round steps no actor still ends its episode: the divergence
    check reads only the losses that this run computed."""
    delay = dataclasses.fields(runpy.run_path(str(ROOT / f"{algorithm}.py"),
                                              run_name="definitions")["Args"])
    delay = next(f.default for f in delay if f.name == "policy_delay")
    assert delay >= 2  # what makes a round count matter
    one_round_a_batch = [*TINY, "--update-every", "400"]  # 16 copies x 25 steps
    flags = [*one_round_a_batch, "--total-episodes", "48", "--output-dir", str(tmp_path / "0")]
    with contextlib.redirect_stdout(io.StringIO()):
        assert run_in_process(algorithm, *flags) == 0
        checkpoint, rounds = os.path.join(only_run_dir(tmp_path / "0"), "model.pt"), []
        for k in range(1, delay + 1):  # each resume adds one round
            saved = torch.load(checkpoint, weights_only=True)["trained_for"]
            rounds.append(saved[2])
            flags = ["--init-from", checkpoint, "--total-episodes", str(saved[0] + 32),
                     "--output-dir", str(tmp_path / str(k))]
            assert run_in_process(algorithm, *flags) == 0, f"resumed from round {saved[2]}"
            checkpoint = os.path.join(only_run_dir(tmp_path / str(k)), "model.pt")
    assert sorted(r % delay for r in rounds) == list(range(delay))
    episodes, steps, last = torch.load(checkpoint, weights_only=True)["trained_for"]
    assert last == rounds[-1] + 1 and steps == 25 * episodes


def test_a_signal_during_evaluation_ends_it_with_one_sentence(tmp_path, trained_run, monkeypatch,
                                                             capsys):
    """Ctrl-C (and SIGTERM) during --eval-only: noted like training's, also when it lands inside a
    pymunk callback, which would swallow a KeyboardInterrupt: the rollout stops at its next step,
    no eval.json is written, and the handlers are given back."""
    checkpoint = os.path.join(trained_run("maddpg"), "model.pt")  # trained before the patch
    capsys.readouterr()
    ffi, step, steps = cffi.FFI(), WargameEnv.step, []

    def step_with_a_signal_inside_a_callback(self, actions):
        steps.append(self)
        if len(steps) == 3:
            handle = ffi.gc(ffi.new("char[1]"), lambda _: signal.raise_signal(signal.SIGINT))
            del handle
        return step(self, actions)

    monkeypatch.setattr(WargameEnv, "step", step_with_a_signal_inside_a_callback)
    handler = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
    try:
        code = run_in_process("maddpg", "--eval-only", "--checkpoint", checkpoint, "--output-dir",
                              str(tmp_path))
    finally:
        given_back = signal.signal(signal.SIGINT, handler)
    assert code == 130 and given_back is signal.default_int_handler
    assert len(steps) == 3  # stopped at the next step
    err = capsys.readouterr().err
    assert "evaluation stopped by SIGINT: no eval.json written in" in err, err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert not os.path.exists(os.path.join(only_run_dir(tmp_path), "eval.json"))


def test_sigterm_while_the_gif_is_drawn_leaves_no_partial_gif(tmp_path, trained_run, monkeypatch,
                                                             capsys):
    import matplotlib.animation

    checkpoint = os.path.join(trained_run("maddpg"), "model.pt")  # trained before the patch
    capsys.readouterr()
    grab, frames = matplotlib.animation.PillowWriter.grab_frame, []

    def grab_with_a_signal(self, **kwargs):
        frames.append(self)
        if len(frames) == 5:
            signal.raise_signal(signal.SIGTERM)
        return grab(self, **kwargs)

    monkeypatch.setattr(matplotlib.animation.PillowWriter, "grab_frame", grab_with_a_signal)
    assert run_in_process("maddpg", "--eval-only", "--checkpoint", checkpoint, "--capture-gif",
                          "--output-dir", str(tmp_path)) == 130
    assert "evaluation stopped by SIGTERM" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    run_dir = only_run_dir(tmp_path)
    left = os.listdir(run_dir)
    assert "eval.json" not in left and not [name for name in left if ".tmp" in name]
    with PIL.Image.open(os.path.join(run_dir, "trajectory.gif")) as gif:  # drawn whole, then ended
        assert gif.n_frames == len(frames) == 21  # TINY's 20 evaluation steps and the start


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_every_network_fits_at_the_limits_of_its_args(algorithm):
    """training_run.LIMITS promises that at the largest N and width a script accepts, its actor and
    critic with their targets, gradients and Adam's two moments fit in 6 GiB: counted on torch's
    meta device, which allocates nothing."""
    found = runpy.run_path(str(ROOT / f"{algorithm}.py"), run_name="definitions")
    n, width = training_run.LIMITS["num_agents"], training_run.LIMITS["hidden_dim"]
    obs_dim = WargameEnv().obs_dim  # the widest world these scripts build (share_covered on)
    sizes = {"maddpg": (n, obs_dim, 3, width), "rmaddpg": (n, obs_dim, 3, width),
             "graph_maddpg": (obs_dim, 3, width, training_run.LIMITS["graph_taps"]),
             "graph_transformer_maddpg": (obs_dim, 3, width, training_run.LIMITS["graph_taps"],
                                          training_run.LIMITS["heads"])}[algorithm]
    with torch.device("meta"):
        networks = [found["Actor"](*sizes), found["Critic"](*sizes)]
    parameters = sum(p.numel() for net in networks for p in net.parameters())
    assert parameters > 0 and 5 * 4 * parameters < 6 * 2**30


def test_the_soft_update_moves_every_target_by_tau_in_delayed_rounds_only(algorithm, tmp_path,
                                                                          monkeypatch):
    """theta' <- tau theta + (1 - tau) theta' (Algorithm 1), with TD3's delay: between the critic
    steps of rounds r and r + 1, every target parameter moves by exactly tau toward its online
    parameter (as it is after round r's steps) where r is a multiple of policy_delay, and not at
    all in the other rounds; the online actor moves in those rounds only."""
    found, taken = run_watching_the_critic_steps(algorithm, monkeypatch, "--output-dir",
                                                 str(tmp_path))
    tau, delay = found["args"].tau, found["args"].policy_delay
    assert len(taken) == found["update_rounds"] > 2 * delay
    for r, (before, after) in enumerate(zip(taken, taken[1:])):
        for net in ("actor", "critic"):
            pairs = zip(before[f"target_{net}"], after[f"target_{net}"], after[net])
            for old, new, online in pairs:
                expected = torch.lerp(old, online, tau) if r % delay == 0 else old
                assert torch.equal(new, expected), (r, net)
        moved = any(not torch.equal(a, b) for a, b in zip(before["actor"], after["actor"]))
        assert moved == (r % delay == 0), r


def tampered(trained_run, tmp_path, change):
    """maddpg's trained model.pt with change(state) applied, saved as tmp_path / t.pt."""
    state = torch.load(os.path.join(trained_run("maddpg"), "model.pt"), weights_only=True)
    change(state)
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(20_000)  # a nest as deep as torch.save can write
    try:
        torch.save(state, tmp_path / "t.pt")
    finally:
        sys.setrecursionlimit(limit)
    return str(tmp_path / "t.pt")


def critic_adam(state):
    return state["critic_optimizer"]["param_groups"][0]


ADAM_SETTINGS = {"eps": "x", "betas": (5.0,), "weight_decay": "x", "capturable": True,
                 "maximize": True}
"""settings of a checkpoint's Adam that once ended a resumed run in a traceback at its first round
or trained it the wrong way (maximize: to a critic loss of 126,057), and one that scales by -1e6"""


@pytest.fixture(scope="module")
def resumed_from(trained_run, tmp_path_factory):
    """model.pt of a TINY run of maddpg.py resumed with --init-from its trained checkpoint changed
    by change(state) (None: as it is, run once)."""
    clean = {}

    def resume(change=None):
        if change is None and clean:
            return clean["model"]
        folder = tmp_path_factory.mktemp("resumed")
        checkpoint = tampered(trained_run, folder, change or (lambda state: None))
        flags = [*TINY, "--total-episodes", "64", "--policy-delay", "1", "--init-from", checkpoint,
                 "--output-dir", str(folder / "out")]
        with contextlib.redirect_stdout(io.StringIO()):
            assert run_in_process("maddpg", *flags) == 0
        model = torch.load(os.path.join(only_run_dir(folder / "out"), "model.pt"),
                           weights_only=True)
        if change is None:
            clean["model"] = model
        return model

    return resume


@pytest.mark.parametrize("setting, value", [*ADAM_SETTINGS.items(), ("weight_decay", -1e6)])
def test_a_checkpoints_adam_settings_are_not_taken_only_its_moments(setting, value, resumed_from):
    """--init-from takes Adam's moments and step count from a checkpoint, and the script's own
    settings, as it takes its own lr: the run trains as one from a clean checkpoint does."""
    def change(state):
        critic_adam(state)[setting] = value

    clean, changed = resumed_from(), resumed_from(change)
    assert critic_adam(changed) == critic_adam(clean)
    assert all(torch.equal(changed_weight, clean_weight) for changed_weight, clean_weight in
               zip(changed["critic"].values(), clean["critic"].values()))


def first_moments(state):
    return next(iter(state["critic_optimizer"]["state"].values()))


OTHER_TENSORS = [  # (case, change, what the sentence says)
    ("a negative step", lambda s: first_moments(s).update(step=torch.tensor(-3.0)),
     "the critic_optimizer in {path} does not fit"),
    ("a step of 2.5", lambda s: first_moments(s).update(step=torch.tensor(2.5)),
     "the critic_optimizer in {path} does not fit"),
    ("sparse weights", lambda s: s["actor"].update({k: v.to_sparse() for k, v in
                                                    s["actor"].items()}),
     "{path} holds sparse or meta tensors in its actor"),
    ("meta weights", lambda s: s["actor"].update({k: torch.empty_like(v, device="meta")
                                                  for k, v in s["actor"].items()}),
     "{path} holds sparse or meta tensors in its actor"),
    ("complex weights", lambda s: s["actor"].update({k: v.to(torch.complex64) for k, v in
                                                     s["actor"].items()}),
     "{path} holds complex values in its actor"),
    ("a nest 5,000 deep", lambda s: s["actor"].update(deep=functools.reduce(
        lambda nest, _: [nest], range(5000), [])), "{path}"),
]


@pytest.mark.parametrize("case, change, message, load", [
    (*each, load) for each in OTHER_TENSORS for load in LOADS
    if load == LOADS[1] or "optimizer" not in each[2]])  # --eval-only reads no optimizer
def test_a_checkpoint_of_other_tensors_or_counts_is_refused_in_one_sentence(
        case, change, message, load, trained_run, tmp_path, capsys):
    path = tampered(trained_run, tmp_path, change)
    capsys.readouterr()
    assert run_in_process("maddpg", *load, path, "--output-dir", str(tmp_path / "out")) == 2
    err = capsys.readouterr().err
    assert message.format(path=path) in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_init_from_a_link_to_a_model_reads_the_rows_beside_the_model(trained_run, tmp_path):
    """The resumed run's progress.csv starts with the rows of the run the link points to."""
    origin = trained_run("maddpg")
    os.symlink(os.path.join(origin, "model.pt"), tmp_path / "link.pt")
    flags = [*TINY, "--total-episodes", "48", "--init-from", str(tmp_path / "link.pt"),
             "--output-dir", str(tmp_path / "out")]
    with contextlib.redirect_stdout(io.StringIO()):
        assert run_in_process("maddpg", *flags) == 0
    rows = read_progress(only_run_dir(tmp_path / "out"))
    before = read_progress(origin)
    assert rows[:len(before)] == before and int(rows[-1]["episode"]) == 48


def with_file_size_limit(limit):
    """A subprocess's preexec_fn: files it writes may not grow past `limit` bytes (ulimit -f)."""
    import resource

    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


@pytest.mark.parametrize("limit, unwritten, left", [
    (1, "cannot hold a run folder: File too large", False),  # not even args.json
    (30_000, "cannot write model.pt", True)])  # progress.csv, and the curve if it is small
def test_a_full_disk_is_said_in_one_sentence(limit, unwritten, left, tmp_path):
    """What could not be written, in one sentence; a run refused before it began leaves no folder
    behind, one refused at the save keeps its progress.csv."""
    done = run_subprocess("maddpg", *TINY, "--output-dir", str(tmp_path / "out" / "runs"),
                          preexec_fn=with_file_size_limit(limit))
    said = done.stderr.strip().splitlines()[-1]  # after the progress bar's lines
    assert done.returncode == 2 and unwritten in said and "Traceback" not in done.stderr, said
    if left:
        assert os.path.getsize(os.path.join(only_run_dir(tmp_path / "out" / "runs"),
                                            "progress.csv")) > 0
    else:
        assert not (tmp_path / "out").exists()


def test_ctrl_c_while_a_checkpoint_is_read_ends_in_one_line(trained_run, tmp_path):
    """Before a run notes its signals (here inside torch.load), Ctrl-C ends it in one line with
    exit status 130, not a KeyboardInterrupt traceback, and nothing is written."""
    code = ("import runpy, sys, torch\n"
            "def load(*args, **kwargs):\n    raise KeyboardInterrupt\n"
            "torch.load = load\n"
            f"sys.argv = ['maddpg.py', '--eval-only', '--checkpoint', "
            f"{os.path.join(trained_run('maddpg'), 'model.pt')!r}, '--output-dir', "
            f"{str(tmp_path / 'out')!r}]\n"
            "runpy.run_path('maddpg.py', run_name='__main__')\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 130 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip() == "maddpg.py: stopped by Ctrl-C"
    assert not (tmp_path / "out").exists()


def test_a_stop_is_honoured_between_the_update_rounds_of_a_step(algorithm, tmp_path,
                                                                monkeypatch):
    """With many rounds per env step (--update-every 1: 16 a step here), a signal noted in the
    first round stops the step's rounds after it: the saved model counts one round."""
    init = training_run.TrainingRun.__init__

    def init_and_signal(self, args, variant, modules, policy_factory):
        init(self, args, variant, modules, policy_factory)
        modules["critic_optimizer"].register_step_post_hook(
            lambda *_: self.stop_signals.append(signal.SIGINT))

    monkeypatch.setattr(training_run.TrainingRun, "__init__", init_and_signal)
    flags = [*TINY, "--update-every", "1", "--output-dir", str(tmp_path)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert run_in_process(algorithm, *flags) == 130
    saved = torch.load(os.path.join(only_run_dir(tmp_path), "model.pt"), weights_only=True)
    assert saved["trained_for"][2] == 1


@pytest.mark.parametrize("case, message", [
    ("a folder", "checkpoint {path} is a folder: give the model.pt in it"),
    ("a link loop", "checkpoint {path} is a link in a loop"),
    ("a dangling link", "checkpoint {path} is a link to {tmp}/gone.pt, which does not exist")])
def test_a_checkpoint_that_is_no_file_is_named_for_what_it_is(case, message, tmp_path, capsys):
    path = tmp_path / "model.pt"
    if case == "a folder":
        path.mkdir()
    elif case == "a link loop":
        os.symlink(tmp_path / "other.pt", path)
        os.symlink(path, tmp_path / "other.pt")
    else:
        os.symlink(tmp_path / "gone.pt", path)
    flags = ["--eval-only", "--checkpoint", str(path), "--output-dir", str(tmp_path / "o")]
    assert run_in_process("maddpg", *flags) == 2
    err = capsys.readouterr().err
    assert message.format(path=path, tmp=tmp_path) in err and len(err.strip().splitlines()) == 1


def test_init_from_a_trained_network_alone_says_what_it_lacks(tmp_path, capsys):
    """results/networks/ keeps actors alone: --init-from says so, not that a critic does not fit."""
    network = ROOT / "results" / "networks" / "maddpg__n3__s1.pt"
    assert run_in_process("maddpg", "--init-from", str(network), "--output-dir",
                          str(tmp_path)) == 2
    err = capsys.readouterr().err
    assert f"{network} holds the actor alone, not its critic, target_actor" in err
    assert "--eval-only --checkpoint evaluates this one" in err and not os.listdir(tmp_path)


def test_an_actor_that_does_not_fit_names_the_args_it_trained_with(tmp_path, capsys):
    """A network of the default world evaluated where no target is shared: the flag is named."""
    network = ROOT / "results" / "networks" / "maddpg__n3__s1.pt"
    flags = ["--eval-only", "--checkpoint", str(network), "--no-share-covered", "--output-dir",
             str(tmp_path)]
    assert run_in_process("maddpg", *flags) == 2
    assert (f"the actor in {network} does not fit what these arguments build (--share-covered "
            "False against its True)") in capsys.readouterr().err


def test_eval_json_takes_a_checkpoints_origin_only_where_it_names_a_model(trained_run, tmp_path):
    """eval.json repeats where an evaluated model trained from: a model file's path, not whatever
    string a checkpoint carries."""
    state = torch.load(os.path.join(trained_run("maddpg"), "model.pt"), weights_only=True)
    for origin, written in (("/etc/passwd", ""), ("runs/a/model.pt", "runs/a/model.pt")):
        state["args"]["init_from"] = origin
        torch.save(state, tmp_path / "odd.pt")
        out = tmp_path / origin.replace("/", "_")
        flags = ["--eval-only", "--checkpoint", str(tmp_path / "odd.pt"), "--eval-episodes", "2",
                 "--eval-max-steps", "5", "--no-capture-gif", "--output-dir", str(out)]
        with contextlib.redirect_stdout(open(os.devnull, "w")):
            assert run_in_process("maddpg", *flags) == 0
        assert read_json(os.path.join(only_run_dir(out), "eval.json"))["init_from"] == written

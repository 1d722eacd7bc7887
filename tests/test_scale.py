"""scale/target_attention_maddpg.py, past the paper: its diff from graph_transformer_maddpg.py is
the idea alone (with its options off it trains as the transformer does), its shared blocks are the
ladder's, and its target attention reads a set of any size."""

import contextlib
import os
import runpy
import shutil

import pytest
import torch

from conftest import ROOT, TINY, changed_lines, only_run_dir, read_json, run_for_globals
from env_wargame import WargameEnv
from test_variants import shared_blocks

SCRIPT = os.path.join("scale", "target_attention_maddpg")
scale = runpy.run_path(str(ROOT / f"{SCRIPT}.py"), run_name="scale_module")  # definitions only
HIDDEN, HEADS = scale["Args"].hidden_dim, scale["Args"].heads
THE_IDEA_ALONE = 87
"""`diff graph_transformer_maddpg.py scale/target_attention_maddpg.py | grep -c '^[<>]'` today"""


def test_its_shared_blocks_are_the_ladders():
    assert shared_blocks(SCRIPT) == shared_blocks("maddpg")


@pytest.mark.skipif(shutil.which("diff") is None, reason="needs the diff command")
def test_its_diff_from_the_transformer_is_the_idea_alone():
    assert changed_lines("graph_transformer_maddpg", SCRIPT) <= THE_IDEA_ALONE


def run_files(folder):
    """progress.csv without its times and eval.json without the decision time of a run folder."""
    run_dir = only_run_dir(folder)
    with open(os.path.join(run_dir, "progress.csv")) as f:
        rows = [line.split(",") for line in f.read().splitlines()]
    timed = [rows[0].index(column) for column in ("sps", "wall_time")]
    evaluation = read_json(os.path.join(run_dir, "eval.json"))
    for each in (evaluation, *evaluation["by_num_agents"].values()):
        each.pop("decision_ms")
    return [[v for i, v in enumerate(row) if i not in timed] for row in rows], evaluation


def test_with_its_options_off_it_trains_as_the_transformer_does(tmp_path):
    """--no-target-tokens --target-slots 3 --no-share-target-distances: the world and the networks
    of graph_transformer_maddpg.py, so the same TINY run, float for float."""
    off = ["--no-target-tokens", "--target-slots", "3", "--no-share-target-distances"]
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        run_for_globals("graph_transformer_maddpg", *TINY, "--output-dir", str(tmp_path / "gt"))
        run_for_globals(SCRIPT, *TINY, *off, "--output-dir", str(tmp_path / "scale"))
    assert run_files(tmp_path / "gt") == run_files(tmp_path / "scale")


def target_slots(batch, n, seed=0):
    """Observations of n UAVs with 6 target slots (share_covered's width: dx, dy, taken, present),
    and the slot width and count that the networks are built with."""
    world = WargameEnv(n, num_envs=batch, seed=seed, k_targets=6)
    obs, _ = world.reset()
    return torch.as_tensor(obs), (world.target_slot_dim, world.k_targets)


def test_target_attention_reads_a_set_of_any_size_and_nothing_when_none_is_reported():
    """--target-tokens: the reader's output does not change when the targets are listed in another
    order, nor when empty slots (present 0) are added; with no target reported (the memory
    world's steps between reports) every weight is 0, so it reads the rest of o_i alone, and its
    gradients are finite."""
    torch.manual_seed(0)
    obs, (width, count) = target_slots(4, 6)
    reader = scale["TargetAttention"](obs.shape[-1], width, count, HIDDEN, HEADS)
    out = reader(obs)
    slots = obs[..., 5:5 + width * count].unflatten(-1, (count, width))
    rest = torch.cat([obs[..., :5], obs[..., 5 + width * count:]], dim=-1)
    shuffled = slots[..., torch.randperm(count), :]
    padded = torch.cat([shuffled, torch.zeros(4, 6, 3, width)], dim=-2)  # 3 absent slots more
    for other in (shuffled, padded):
        obs_other = torch.cat([obs[..., :5], other.flatten(-2), obs[..., 5 + width * count:]], -1)
        assert torch.allclose(reader(obs_other), out, atol=1e-5)
    blank = torch.cat([obs[..., :5], torch.zeros_like(slots).flatten(-2), rest[..., 5:]], dim=-1)
    blank.requires_grad_(True)
    alone = torch.relu(reader.W_o.bias + reader.W_r(rest))  # sum_t a_it (v_t + e_it) = 0
    assert torch.allclose(reader(blank), alone, atol=1e-6)
    reader(blank).sum().backward()
    assert torch.isfinite(blank.grad).all()
    assert all(torch.isfinite(p.grad).all() for p in reader.parameters())


def test_target_tokens_train_on_3_uavs_and_act_on_20(tmp_path):
    """One network for any N: a TINY run of the script's defaults builds readers in both networks,
    trains them (the readers have moved away from their target copies) and its evaluation on 6
    and 20 UAVs runs, the same network."""
    with contextlib.redirect_stdout(open(os.devnull, "w")):
        run = run_for_globals(SCRIPT, *TINY, "--eval-num-agents", "6", "20", "--output-dir",
                              str(tmp_path))
    assert all(isinstance(run[n].read_targets, run["TargetAttention"]) for n in ("actor", "critic"))
    for name in ("actor", "critic"):
        trained, target = (run[net].read_targets.W_q.weight for net in (name, f"target_{name}"))
        assert not torch.equal(trained, target), name
    evaluation = read_json(os.path.join(only_run_dir(tmp_path), "eval.json"))
    assert set(evaluation["by_num_agents"]) == {"6", "20"}
    width = WargameEnv(k_targets=6, share_target_distances=True).obs_dim  # its world's options
    assert run["buffer"]["obs"].shape[-1] == width
    sizes = (WargameEnv().obs_dim, 3, HIDDEN, 3, HEADS)
    assert all(scale[net](*sizes).read_targets is None for net in ("Actor", "Critic"))


def test_no_line_of_the_ladder_names_the_scale_options():
    """The four scripts and their plumbing teach the paper alone: what scale/ adds is not there."""
    words = ("target_tokens", "target-tokens", "TargetAttention", "target_slots", "target-slots",
             "share_target_distances", "share-target-distances")
    for name in ("maddpg", "rmaddpg", "graph_maddpg", "graph_transformer_maddpg", "training_run"):
        text = (ROOT / f"{name}.py").read_text()
        assert not [word for word in words if word in text], name

"""Table 1 on this world, read off the finished runs' eval.json and progress.csv: the full table
(table.md), the short one that the README copies, and the readers the claims share."""

import csv
import os

import numpy as np

import env_wargame
from benchmarking.rows import (CURRICULUM_NUM_AGENTS, FAR_NUM_AGENTS, MEMORY_PAIRS, MEMORY_WORLD,
                               curriculum, evaluation_budget, finished, run_folder)
from benchmarking.sweep import binned, read_json


def mean_std(values, digits=2):
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def read_progress(folder):
    with open(os.path.join(folder, "progress.csv")) as f:
        return list(csv.DictReader(f))


def thousands(episodes):
    """A count of episodes as the tables give it: 49k, or as it is below 1,000."""
    return f"{episodes / 1000:.0f}k" if episodes >= 1000 else str(episodes)


def flattens_by(rows, share=0.95, window=0.05):
    """The first episode by which a training curve has made `share` of its rise: the team return of
    the binned curve (what the records keep, so a run and its record give one episode) averaged
    over the last `window` of the run's episodes, from its first value to its last."""
    rows = binned(rows)
    episodes = np.array([float(r["episode"]) for r in rows])
    returns = np.array([float(r["team_return"]) for r in rows])
    start = np.searchsorted(episodes, episodes - window * episodes[-1], side="right")
    sums = np.concatenate([[0.0], np.cumsum(returns)])
    smooth = (sums[1:] - sums[start]) / (np.arange(1, len(rows) + 1) - start)
    rise = smooth - smooth[0]
    return int(episodes[np.argmax(rise >= share * rise[-1])])


def load_runs(args, variant, num_agents, seeds):
    """(eval.json, last progress.csv row) of every finished run of this row at this N."""
    folders = [finished(run_folder(args, variant, num_agents, seed)) for seed in seeds]
    return [(read_json(os.path.join(folder, "eval.json")), read_progress(folder)[-1])
            for folder in folders if folder]


def evaluations_at(args, variant, num_agents, seeds):
    """Evaluations at N: of the runs trained at scale (a graph row's curriculum on 6 UAVs is also
    evaluated on 9), and zero-shot of the runs trained on 3 (the graph rows)."""
    def at(trained_on):
        return [e if trained_on == num_agents else e["by_num_agents"][str(num_agents)]
                for e, _ in load_runs(args, variant, trained_on, seeds)
                if trained_on == num_agents or str(num_agents) in e.get("by_num_agents", {})]

    return at(CURRICULUM_NUM_AGENTS if curriculum(variant) else num_agents), at(3)


def trained_label(variant):
    """How a row's runs at scale were trained, as the table and the claims name it."""
    return f" (3 → {CURRICULUM_NUM_AGENTS} UAVs)" if curriculum(variant) else ""


def baseline(args, name, num_agents):
    """The oracle's or the random policy's summary at N, on the evaluation's budget."""
    episodes, max_steps = evaluation_budget(args)
    return env_wargame.baselines(num_agents, episodes=episodes, max_steps=max_steps)[name]


def steps_cell(evaluations, score=False):
    """Mean ± std over seeds of the steps to reach the goal, with the success fraction (and the
    normalised score and the fraction of targets covered at the last step, where recorded)."""
    if not evaluations:
        return "-"
    steps = mean_std([e["steps_to_goal_mean"] for e in evaluations], 1)
    cell = f"{steps} ({np.mean([e['success_rate'] for e in evaluations]):.2f})"
    if not score:
        return cell
    cell += f", score {mean_std([e['normalized_score'] for e in evaluations], 2)}"
    covered = [e.get("coverage_at_end") for e in evaluations]
    return cell if None in covered else cell + f", covered {mean_std(covered, 2)}"


def end_cell(evaluations):
    """Where the UAVs are at the last evaluation step: each target's distance to its nearest UAV,
    and UAV speed (a policy that circles its targets shows a gap above the goal radius, 0.1, at a
    speed well above 0)."""
    gaps, speeds = ([e.get(key) for e in evaluations]
                    for key in ("target_gap_at_end", "speed_at_end"))
    return "-" if not gaps or None in gaps else f"{mean_std(gaps, 3)}, {mean_std(speeds, 3)}"


def far_cell(args, variant, seeds, short=False):
    """At N = 12, 15 and 20, a graph row's 6-UAV network as it is: score (success), mean ± std over
    seeds, or (short) the mean success alone."""
    trained = [evaluations_at(args, variant, n, seeds)[0] for n in FAR_NUM_AGENTS]
    if not curriculum(variant) or not all(trained):
        return "-"
    if short:
        return " / ".join(f"{np.mean([e['success_rate'] for e in at]):.2f}" for at in trained)
    return " / ".join(f"{mean_std([e['normalized_score'] for e in at], 2)} "
                      f"({mean_std([e['success_rate'] for e in at], 2)})" for at in trained)


def table(args, variants, seeds):
    """Every row's cells, mean ± std over seeds, then the oracle and the random policy."""
    far = " / ".join(map(str, FAR_NUM_AGENTS))
    head = ("| row | return per agent 1 / 2 / 3 (N = 3) | steps to goal (success), N = 3 | "
            "N = 6: steps, score, targets covered | N = 9: the same | "
            f"N = {far}: score (success), the 6-UAV network as it is | score (N = 3) | "
            "at the end, N = 3: target gap, speed | decision ms | training s | "
            "env-steps/s |")
    lines = [head, "|" + "---|" * 11]
    for variant in variants:
        at_three = load_runs(args, variant, 3, seeds)
        evaluations = [e for e, _ in at_three]
        returns = " / ".join(mean_std([e["return_per_agent"][i] for e in evaluations], 1)
                             for i in range(3)) if evaluations else "-"
        cells = [variant, returns, steps_cell(evaluations)]
        for n in (6, 9):
            trained, zero_shot = evaluations_at(args, variant, n, seeds)
            parts = [steps_cell(trained, score=True) + trained_label(variant)] if trained else []
            parts += [steps_cell(zero_shot, score=True) + " zero-shot"] if zero_shot else []
            cells.append("; ".join(parts) or "-")
        cells += [far_cell(args, variant, seeds),
                  mean_std([e["normalized_score"] for e in evaluations], 3),
                  end_cell(evaluations),
                  mean_std([e["decision_ms"] for e in evaluations], 3),
                  mean_std([float(row["wall_time"]) for _, row in at_three], 0),
                  mean_std([float(row["sps"]) for _, row in at_three], 0)]
        lines.append("| " + " | ".join(cells) + " |")
    for name in ("oracle", "random"):
        base = {n: baseline(args, name, n) for n in (3, 6, 9)}
        returns = " / ".join(f"{r:.1f}" for r in base[3]["return_per_agent"])
        steps = [steps_cell([base[n]]) for n in (3, 6, 9)]
        score = 1.0 if name == "oracle" else 0.0  # the two ends of the normalised scale
        far = " / ".join(f"{score:.2f} ({baseline(args, name, n)['success_rate']:.2f})"
                         for n in FAR_NUM_AGENTS)
        lines.append(f"| {name} | {returns} | {' | '.join(steps)} | {far} | {score:.3f} | "
                     f"{end_cell([base[3]])} | - | - | - |")
    return "\n".join(lines)


def short_table(args, variants, seeds):
    """Table 1 in short, the means over seeds of its main cells: the table the README copies."""
    def mean(evaluations, key, digits):
        return f"{np.mean([e[key] for e in evaluations]):.{digits}f}" if evaluations else "-"

    def at_scale(evaluations):  # trained on more, zero-shot
        return " / ".join(f"{mean(e, 'normalized_score', 2)} ({mean(e, 'success_rate', 2)})"
                          if e else "-" for e in evaluations)

    lines = ["| row | seeds | score, N = 3 | success | steps to goal | N = 6: score (success), "
             "trained on more / zero-shot | N = 9: the same | N = "
             f"{' / '.join(map(str, FAR_NUM_AGENTS))}: success, the 6-UAV network | training s | "
             "curve flattens by |", "|" + "---|" * 10]
    for variant in variants:
        runs = load_runs(args, variant, 3, seeds)
        evaluations = [e for e, _ in runs]
        steps = [e["steps_to_goal_mean"] for e in evaluations if e["steps_to_goal_mean"]]
        cells = [variant, str(len(runs)), mean(evaluations, "normalized_score", 3),
                 mean(evaluations, "success_rate", 2), f"{np.mean(steps):.1f}" if steps else "-",
                 *(at_scale(evaluations_at(args, variant, n, seeds)) for n in (6, 9)),
                 far_cell(args, variant, seeds, short=True),
                 f"{np.mean([float(row['wall_time']) for _, row in runs]):,.0f}" if runs else "-",
                 flattening_cell(args, variant, seeds)]
        lines.append("| " + " | ".join(cells) + " |")
    oracle = [baseline(args, "oracle", n) for n in (3, 6, 9)]
    steps, success = f"{oracle[0]['steps_to_goal_mean']:.1f}", f"{oracle[0]['success_rate']:.2f}"
    scale = [f"1.00 ({b['success_rate']:.2f})" for b in oracle[1:]]  # its score is 1 by definition
    far = " / ".join(f"{baseline(args, 'oracle', n)['success_rate']:.2f}" for n in FAR_NUM_AGENTS)
    lines.append(f"| oracle | - | 1.000 | {success} | {steps} | {scale[0]} | {scale[1]} | {far} "
                 "| - | - |")
    return "\n".join(lines)


def flattening_cell(args, variant, seeds):
    """Where each seed's 3-UAV curve flattens (flattens_by), of the episodes it trained."""
    folders = [finished(run_folder(args, variant, 3, seed)) for seed in seeds]
    curves = [read_progress(folder) for folder in folders if folder]
    if not curves:
        return "-"
    each = " / ".join(thousands(flattens_by(rows)) for rows in curves)
    return f"{each} of {thousands(int(float(curves[0][-1]['episode'])))}"


def memory_table(args, seeds):
    """The paper's two RNN claims on both worlds: score and success on 3 UAVs, mean ± std over
    seeds, of each row without memory and of its twin with it."""
    def cell(row):
        evaluations = [e for e, _ in load_runs(args, row, 3, seeds)]
        if not evaluations:
            return "-"
        return (f"{mean_std([e['normalized_score'] for e in evaluations], 3)} / "
                f"{mean_std([e['success_rate'] for e in evaluations], 2)} ({len(evaluations)})")

    lines = ["| world | without memory: score / success (seeds) | with memory: the same |",
             "|---|---|---|"]
    for without, with_memory in MEMORY_PAIRS:
        for world, suffix in (("the default", ""), (f"`{' '.join(MEMORY_WORLD)}`",
                                                     ", memory world")):
            lines.append(f"| {world}: {without} against {with_memory} | {cell(without + suffix)} "
                         f"| {cell(with_memory + suffix)} |")
    return "\n".join(lines)

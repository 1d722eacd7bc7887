"""The paper's claims about its Table 1, each checked on the finished runs of the rows it is about:
the evidence (mean ± std over seeds), what the rows differ in, and a verdict that weighs the gap
against the seeds' spread."""

import numpy as np

from benchmarking.rows import args_apart, evaluation_budget
from benchmarking.tables import evaluations_at, load_runs, mean_std, trained_label

EVERY_ROW = ["MADDPG", "RMADDPG", "Graph", "GT on critic", "GT on actor"]
CLAIMS = [
    # (claim, metric, the row it says does better, the rows it says do worse, what those rows
    # differ in: one thing where a controlled pair exists, else every difference)
    ("GT on critic and actor earns the most reward per agent", "reward", "GT on critic and actor",
     EVERY_ROW, "everything: scripts, widths, batch sizes, rates and budgets"),
    ("RMADDPG earns more than MADDPG", "reward", "RMADDPG", ["MADDPG"], "a GRU in the actor"),
    ("MADDPG earns more than the graph convolution alone", "reward", "MADDPG", ["Graph"],
     "per-agent layers against shared graph filters"),
    ("Attention earns more than graph convolution", "reward", "GT on critic and actor",
     ["GT script, graph filters"], "attention against graph filters in both networks"),
    ("The RNN earns more than no RNN, in the graph transformer", "reward",
     "GT on critic and actor", ["GT script, no RNN"],
     "GRU states carried through the episode against zeroed ones"),
    ("GT on critic and actor earns more than on either alone", "reward", "GT on critic and actor",
     ["GT on actor", "GT on critic"], "attention in the other network too"),
    ("GT on actor earns more than GT on critic", "reward", "GT on actor", ["GT on critic"],
     "which network has the attention"),
    ("GT on critic and actor reaches the goal in the fewest steps, N = 3", "steps at 3",
     "GT on critic and actor", EVERY_ROW, "everything, as in the first claim"),
    ("GT on critic and actor reaches the goal in the fewest steps, N = 6", "steps at 6",
     "GT on critic and actor", EVERY_ROW, "everything, and the training at scale: a graph row's "
     "3-UAV network through the curriculum, MADDPG and RMADDPG trained on N from scratch"),
    ("GT on critic and actor reaches the goal in the fewest steps, N = 9", "steps at 9",
     "GT on critic and actor", EVERY_ROW, "as at N = 6 (the curriculum's network on 9)"),
    ("RMADDPG earns more than MADDPG, where memory matters", "reward", "RMADDPG, memory world",
     ["MADDPG, memory world"], "a GRU in the actor, on the world of targets every 25 steps"),
    ("The RNN earns more than no RNN, in the graph transformer, where memory matters", "reward",
     "GT on critic and actor, memory world", ["GT script, no RNN, memory world"],
     "GRU states carried against zeroed ones, on the world of targets every 25 steps"),
    ("MADDPG takes the least time per decision", "decision ms", "MADDPG",
     ["RMADDPG", "Graph", "GT on critic", "GT on actor", "GT on critic and actor"], "the networks"),
]
METRICS = {  # what a claim compares: its label in the report, and whether higher is better
    "reward": ("return per agent", True),
    "steps at 3": ("steps to goal, a failed episode counted as the horizon", False),
    "steps at 6": ("steps to goal at N = 6, a failed episode counted as the horizon", False),
    "steps at 9": ("steps to goal at N = 9, a failed episode counted as the horizon", False),
    "decision ms": ("decision ms", False),
}
AT_SCALE = ("steps at 6", "steps at 9")


def metric_values(args, variant, seeds, metric):
    """One value per finished seed, and " (zero-shot)" where N = 6 or 9 comes from the networks
    trained on 3."""
    horizon = evaluation_budget(args)[1]

    def steps(e):  # a failed episode counts as the whole horizon, as the paper's "1000+"
        success = e["success_rate"]
        return success * (e["steps_to_goal_mean"] or 0.0) + (1 - success) * horizon

    if metric in AT_SCALE:
        trained, zero_shot = evaluations_at(args, variant, int(metric[-1]), seeds)
        if trained:
            return [steps(e) for e in trained], trained_label(variant)
        return [steps(e) for e in zero_shot], " (zero-shot)"
    values = {"reward": lambda e: float(np.mean(e["return_per_agent"])), "steps at 3": steps,
              "decision ms": lambda e: e["decision_ms"]}[metric]
    return [values(e) for e, _ in load_runs(args, variant, 3, seeds)], ""


def verdict(better, others, higher_is_better):
    """Whether the values (one per seed) of the row said to be better beat every other row's, on the
    means, and whether each gap is wider than the sum of the two std (else "within the seeds'
    spread")."""
    sign = 1 if higher_is_better else -1
    gaps = [(sign * (np.mean(better) - np.mean(o)), np.std(better) + np.std(o)) for o in others]
    holds = all(gap > 0 for gap, _ in gaps)
    if min(len(better), *map(len, others)) < 2:  # no spread to weigh the gap against
        return ("holds" if holds else "does not hold") + ", on one seed"
    if holds:
        clear = all(gap > width for gap, width in gaps)
    else:
        clear = any(-gap > width for gap, width in gaps)
    return ("holds" if holds else "does not hold") + ("" if clear else ", within the seeds' spread")


def check_claims(args, seeds):
    """Each claim of CLAIMS against the finished runs: a markdown table of the evidence and its
    verdict, which names the rows it is about that have not run yet."""
    lines = ["| the paper's claim | the rows differ in | here: mean ± std over seeds | verdict |",
             "|---|---|---|---|"]
    horizon = evaluation_budget(args)[1]
    for claim, metric, better, worse, difference in CLAIMS:
        measured = {row: metric_values(args, row, seeds, metric) for row in [better, *worse]}
        measured = {row: (values, note) for row, (values, note) in measured.items() if values}
        label, higher_is_better = METRICS[metric]
        digits = 3 if metric == "decision ms" else 1
        evidence = f"{label}: " + "; ".join(f"{row} {mean_std(values, digits)}{note}"
                                            for row, (values, note) in measured.items())
        if better not in measured or len(measured) < 2:
            result = "not measured"
        elif metric.startswith("steps") and all(v == horizon for values, _ in measured.values()
                                                for v in values):
            result = "not decided: no episode of any row reached the goal"  # a tie at the horizon
        else:
            others = [values for row, (values, _) in measured.items() if row != better]
            result = verdict(measured[better][0], others, higher_is_better)
            missing = [row for row in worse if row not in measured]  # a partial sweep says so
            result += f"; not run yet: {', '.join(missing)}" if missing else ""
        if len(worse) <= 2 and metric not in AT_SCALE:
            # a pair of rows (or two) on 3 UAVs: the Args they train with apart, off the scripts
            difference += "; Args: " + "; ".join(
                (f"against {row}, " if len(worse) > 1 else "") + args_apart(better, row)
                for row in worse)
        lines.append(f"| {claim} | {difference} | {evidence if measured else '-'} | {result} |")
    return "\n".join(lines)

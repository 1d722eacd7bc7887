"""--update-cost: the price of one update round and of acting alone, each script at its defaults,
read off the script's own progress.csv (no timer inside the scripts)."""

import os
import subprocess
import sys
import tempfile

import numpy as np
from tqdm import tqdm

from benchmarking.rows import script_defaults, script_path, slug
from benchmarking.tables import read_progress

COST_ROWS = {  # each script at its defaults, and the paper's Eq. (8) actor loss in the transformer
    "maddpg.py": ("maddpg", []),
    "rmaddpg.py": ("rmaddpg", []),
    "graph_maddpg.py": ("graph_maddpg", []),
    "graph_transformer_maddpg.py": ("graph_transformer_maddpg", []),
    "graph_transformer_maddpg.py --no-centralised-gradient": ("graph_transformer_maddpg",
                                                              ["--no-centralised-gradient"]),
}
COST_ROWS_OF_ACTING, COST_ROWS_OF_UPDATES = 24, 8
"""progress.csv rows (one per batch of episodes of all env copies) timed before and after learning
starts"""


def update_cost(script, flags, num_agents, folder, acting=COST_ROWS_OF_ACTING,
                updates=COST_ROWS_OF_UPDATES):
    """(ms per update round, env-steps/s of acting alone) of a script, read off its own
    progress.csv.

    The script runs with its defaults, except that learning starts after `acting` + 1 batches of
    episodes: the rows before time acting alone, the `updates` rows after (past one that warms up)
    time acting plus a known number of rounds.
    """
    defaults = script_defaults(script, "num_envs", "max_steps", "update_every", "batch_size")
    steps_per_row = defaults["num_envs"] * defaults["max_steps"]  # the env steps of a row
    acting_rows = max(acting + 1, -(-defaults["batch_size"] // steps_per_row))
    rows = acting_rows + 1 + updates  # the first row with updates only warms them up
    budget = (f"--num-agents {num_agents} --total-episodes {rows * defaults['num_envs']} "
              f"--learning-starts {acting_rows * steps_per_row} --eval-episodes 1 "
              "--eval-max-steps 2")
    cmd = [sys.executable, script_path(script), *flags, *budget.split(), "--no-capture-gif",
           "--output-dir", folder]
    subprocess.run(cmd, check=True, capture_output=True)
    (run_dir,) = [os.path.join(folder, name) for name in os.listdir(folder)]
    wall = np.diff([0.0] + [float(r["wall_time"]) for r in read_progress(run_dir)])  # s per row
    acting = float(np.mean(wall[1:acting_rows]))  # row 0 pays torch's first calls
    with_updates = float(np.median(wall[acting_rows + 1:]))  # a hiccup skews no mean
    rounds_per_row = steps_per_row / defaults["update_every"]
    return 1000 * (with_updates - acting) / rounds_per_row, steps_per_row / acting


def cost_table(args):
    """The update-round cost of every script at every --num-agents, one run at a time, as a markdown
    table."""
    cells = " | ".join(f"N = {n}: ms per round, env-steps/s acting" for n in args.num_agents)
    lines = [f"| script | {cells} |", "|---|" + "---|" * len(args.num_agents)]
    with tempfile.TemporaryDirectory() as scratch:
        for name, (script, flags) in tqdm(COST_ROWS.items(), unit="script", desc="update cost"):
            cells = []
            for n in args.num_agents:
                ms, sps = update_cost(script, flags, n, os.path.join(scratch, f"{slug(name)}__{n}"))
                cells.append(f"{ms:.1f}, {sps:,.0f}")
            lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)

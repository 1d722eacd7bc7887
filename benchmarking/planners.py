"""--planner-probe: how fast a team covers the targets when only the choice of targets changes,
flown by the oracle's controller on the evaluation's episodes: the optimal matching, a central
planner that matches greedily, and a local rule. The learned team's steps sit among these."""

import numpy as np

import env_wargame

PLANNER_NUM_AGENTS = (3, 6, 9, 12, 20)


def greedy_matching(dist):
    """dist [E, N, N] -> [E, N]: the cheapest UAV-target pair first, then the cheapest left, with
    no swaps afterwards (a central planner that never revises a choice)."""
    E, N, _ = dist.shape
    match, left, envs = np.zeros((E, N), dtype=np.int64), dist.copy(), np.arange(E)
    for _ in range(N):
        uav, target = np.divmod(left.reshape(E, -1).argmin(axis=1), N)
        match[envs, uav] = target
        left[envs, uav, :], left[envs, :, target] = np.inf, np.inf
    return match


def nearest_unclaimed(dist):
    """dist [E, N, N] -> [E, N]: each UAV to its nearest target that no teammate is nearer to,
    its nearest target where every one has a nearer teammate (a local rule: no one plans)."""
    nearest_uav = dist.argmin(axis=1)  # [E, target]
    mine = nearest_uav[:, None, :] == np.arange(dist.shape[1])[None, :, None]  # [E, uav, target]
    return np.where(mine.any(axis=-1), np.where(mine, dist, np.inf).argmin(axis=-1),
                    dist.argmin(axis=-1))


PLANNERS = {"the oracle: optimal matching": None,
            "a central planner matching greedily": greedy_matching,
            "a local rule: the nearest target no teammate is nearer to": nearest_unclaimed}


def planner_table(num_agents=PLANNER_NUM_AGENTS, episodes=100, max_steps=100):
    """Steps to goal (success where below 1) of each planner at each N, as a markdown table."""
    lines = ["| who picks the targets | " + " | ".join(f"N = {n}" for n in num_agents) + " |",
             "|---|" + "---|" * len(num_agents)]
    for name, assign in PLANNERS.items():
        cells = []
        for n in num_agents:
            env = env_wargame.WargameEnv(n, num_envs=episodes, max_steps=max_steps)
            result = env_wargame.summarize(env_wargame.rollout(
                env, lambda obs, info: env.oracle_actions(assign), env_wargame.EVAL_SEED))
            steps, success = result["steps_to_goal_mean"], result["success_rate"]
            cells.append(("-" if steps is None else f"{steps:.1f}")
                         + ("" if success == 1 else f", success {success:.2f}"))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)

"""What a policy without memory can do where the targets are reported every k steps
(`target_report_every`), scripted: at a report it flies like the oracle, in between it has only
its own velocity, the physical state a memoryless network could use as memory. The oracle sees
every target at every step: a full-information bar, and what a memory policy can reach (the
targets do not move, so one report is all it needs)."""

import numpy as np

import env_wargame

REPORT_EVERY = (1, 2, 5, 10, 25, 100)
SPEED_GAIN = 1.0
"""c of "speed as memory": v = c d toward the target, so the speed tells the distance left"""


def memoryless(env, between):
    """act_fn(obs, info) of one rollout: at a report step the oracle's thrust (or, for "speed",
    v = c d toward the oracle's target), in between `between` of coast, hold or speed."""
    step = {"t": 0}

    def act(obs, info):
        reported, step["t"] = step["t"] % env.target_report_every == 0, step["t"] + 1
        vel = obs[..., 3:5].astype(np.float64) * env.max_speed  # the UAV's own, observed
        if reported and between != "speed":
            return env.oracle_actions()
        if reported:  # aim at the oracle's target with a speed that stands for its distance
            cost = np.linalg.norm(env.targets[:, None] - env.xy[:, :, None], axis=-1)
            match = env_wargame.min_cost_matching(cost)
            offset = np.take_along_axis(env.targets, match[..., None], axis=1) - env.xy
            dist = np.linalg.norm(offset, axis=-1, keepdims=True)
            want = offset / np.maximum(dist, 1e-9) * np.minimum(env.max_speed, SPEED_GAIN * dist)
        else:  # coast: no thrust; hold: keep the velocity; speed: v_t+1 = (1 - c dt) v_t
            want = {"coast": vel * (1 - env.damping), "hold": vel,
                    "speed": vel * (1 - SPEED_GAIN * env.dt)}[between]
        thrust = (want - vel * (1 - env.damping)) / (env.max_accel * env.dt)
        actions = np.concatenate([thrust, np.zeros_like(thrust[..., :1])], axis=-1)
        return np.clip(actions, -1.0, 1.0)

    return act


def probe_table(num_agents=3, episodes=100, max_steps=100, report_every=REPORT_EVERY,
                **env_kwargs):
    """Success and normalised score of the oracle and of each memoryless policy at each k, on
    the evaluation's episodes, as a markdown table."""
    base = env_wargame.baselines(num_agents, episodes=episodes, max_steps=max_steps,
                                 **env_kwargs)
    kinds = ("oracle", "coast", "hold", "speed")
    lines = [f"| targets reported every k steps (N = {num_agents}): success / score | "
             "oracle (sees every target) | memoryless: coast | hold velocity | speed as memory |",
             "|---|---|---|---|---|"]
    for k in report_every:
        env = env_wargame.WargameEnv(num_agents, num_envs=episodes, max_steps=max_steps,
                                     target_report_every=k, **env_kwargs)
        cells = []
        for kind in kinds:
            def oracle(obs, info):
                return env.oracle_actions()

            act = oracle if kind == "oracle" else memoryless(env, kind)
            result = env_wargame.rollout(env, act, env_wargame.EVAL_SEED)
            score = env_wargame.normalized_score(result["team_return"].mean(), base)
            cells.append(f"{result['success'].mean():.2f} / {score:.3f}")
        lines.append(f"| k = {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines)

"""The shared world: shapes, determinism, physics rules, reward, baselines, pictures."""

import itertools
import os

import numpy as np
import pytest

import env_wargame
from env_wargame import WargameEnv


def random_actions(env, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (env.num_envs, env.num_agents, 3))


def quiet_env(**kwargs):
    """One copy, no radars, Eq. (10) and the plain target slots unless asked: rewards are the
    coverage term of Eq. (10) alone."""
    kwargs = {"num_agents": 2, "reward": "eq10", "share_covered": False,
              "share_target_distances": False} | kwargs
    env = WargameEnv(num_radars=0, seed=0, **kwargs)
    env.reset()
    return env


@pytest.mark.parametrize("num_agents", [3, 6, 9])
@pytest.mark.parametrize("num_envs", [1, 4])
def test_shapes_and_dtypes(num_agents, num_envs):
    env = WargameEnv(num_agents=num_agents, num_envs=num_envs, seed=1)
    obs, info = env.reset()
    assert obs.shape == (num_envs, num_agents, env.obs_dim) and obs.dtype == np.float32
    obs, rewards, terminated, truncated, info = env.step(random_actions(env))
    E, N = num_envs, num_agents
    assert obs.shape == (E, N, env.obs_dim) and obs.dtype == np.float32
    assert rewards.shape == (E, N) and rewards.dtype == np.float32
    assert terminated.shape == truncated.shape == (E,)
    assert terminated.dtype == truncated.dtype == bool
    expected = {"adj": ((E, N, N), bool), "pos": ((E, N, 3), np.float32),
                "collisions": ((E,), np.int64), "detected": ((E, N), bool),
                "at_goal": ((E, N), bool), "success": ((E,), bool)}
    for key, (shape, dtype) in expected.items():
        assert info[key].shape == shape and info[key].dtype == dtype, key
    assert np.isfinite(obs).all() and np.isfinite(rewards).all()
    assert env.act_dim == 3


@pytest.mark.parametrize("world", [{}, {"share_target_distances": True}])
def test_no_observation_slot_empty_on_3_uavs_is_filled_on_more(world):
    """A network trained on 3 UAVs only reads inputs it has seen: every entry of the observation
    that is ever non-zero on 6 or 9 UAVs is non-zero in some step on 3 (a third teammate slot was
    not, and cost the zero-shot policy on 6 UAVs half its success)."""

    def entries_ever_used(num_agents):
        env = WargameEnv(num_agents=num_agents, num_envs=16, max_steps=25, seed=0, **world)
        actions = np.random.default_rng(0).uniform(-1, 1, (25, 16, num_agents, 3))
        obs, _ = env.reset()
        used = (obs != 0).any(axis=(0, 1))
        for step_actions in actions:
            obs, _, _, _, _ = env.step(step_actions)
            used |= (obs != 0).any(axis=(0, 1))
        return used

    on_three = entries_ever_used(3)
    for n in (6, 9):
        assert not (entries_ever_used(n) & ~on_three).any(), n


@pytest.mark.parametrize("world", [{}, {"share_target_distances": True}])
def test_obs_dim_does_not_depend_on_num_agents(world):
    assert len({WargameEnv(num_agents=n, **world).obs_dim for n in (2, 3, 6, 9, 20)}) == 1


def test_rewards_are_shared_and_episode_truncates_at_horizon():
    env = WargameEnv(num_agents=3, num_envs=2, max_steps=5, seed=0)
    env.reset()
    for t in range(5):
        _, rewards, terminated, truncated, _ = env.step(random_actions(env, t))
        assert (rewards == rewards[:, :1]).all()
        assert not terminated.any()
        assert truncated.all() == (t == 4)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(random_actions(env))


def rollout_observations(env, seed, steps=30):
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    for t in range(steps):
        obs, rewards, _, truncated, _ = env.step(random_actions(env, t))
        trace += [obs, rewards]
        if truncated.all():
            env.reset()
    return trace


def test_same_seed_same_trajectory_bit_for_bit():
    used = WargameEnv(num_agents=6, num_envs=3)
    # an env with history must replay a seed exactly like a fresh one
    rollout_observations(used, seed=99)
    first = rollout_observations(used, seed=7)
    second = rollout_observations(WargameEnv(num_agents=6, num_envs=3), seed=7)
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    other = rollout_observations(WargameEnv(num_agents=6, num_envs=3), seed=8)
    assert not np.array_equal(first[0], other[0])


def test_out_of_range_actions_are_clipped():
    a, b = WargameEnv(seed=3), WargameEnv(seed=3)
    a.reset(), b.reset()
    actions = random_actions(a)
    actions[..., 0] = 5.0
    actions[..., 2] = -7.0
    clipped = np.clip(actions, -1, 1)
    for _ in range(3):
        assert np.array_equal(a.step(actions)[0], b.step(clipped)[0])


@pytest.mark.parametrize(
    "bad, message",
    [(np.zeros((1, 3, 2)), r"\[num_envs, num_agents, 3\] = \[1, 3, 3\]"),
     (np.zeros((3, 3)), r"\[1, 3, 3\]"),
     (np.full((1, 3, 3), np.nan), "finite"),
     (np.full((1, 3, 3), np.inf), "finite")],
)
def test_bad_actions_raise_a_clear_error(bad, message):
    env = WargameEnv(seed=0)
    env.reset()
    with pytest.raises(ValueError, match=message):
        env.step(bad)


@pytest.mark.parametrize(
    "kwargs, message",
    [({"num_agents": 0}, r"num_agents must be an integer in \[1, 64\], got 0"),
     ({"num_agents": 10**9}, r"num_agents must be an integer in \[1, 64\]"),
     ({"num_envs": -1}, r"num_envs must be an integer in \[1, 4096\]"),
     ({"max_steps": 2.5}, r"max_steps must be an integer in \[1, 10000\]"),
     ({"max_steps": 10**12}, r"max_steps must be an integer in \[1, 10000\]"),
     ({"num_radars": -1}, r"num_radars must be an integer in \[0, 64\]"),
     ({"num_radars": True}, r"num_radars must be an integer in \[0, 64\], got True"),
     ({"comm_neighbours": 0}, "comm_neighbours must be a positive integer"),
     ({"target_report_every": 0}, "target_report_every must be a positive integer"),
     ({"z_min": 1.0, "z_max": 0.5}, "z_min must be below z_max"),
     ({"num_envs": env_wargame.MAX_COPIES + 1}, r"num_envs must be an integer in \[1, 4096\]"),
     ({"uav_radius": 0}, "uav_radius must be positive, got 0"),
     ({"max_speed": float("inf")}, "max_speed must be a finite number, got inf"),
     ({"dt": float("nan")}, "dt must be a finite number, got nan"),
     ({"arena_size": 0}, "arena_size must be positive, got 0"),
     ({"damping": 1.5}, r"damping must be in \[0, 1\]"),
     ({"detect_penalty": -1}, "detect_penalty must be non-negative"),
     ({"beta": -2.0}, "beta must be non-negative"),
     ({"comm_range": "far"}, "comm_range must be a finite number, got 'far'"),
     ({"share_covered": 1}, "share_covered must be True or False, got 1"),
     ({"share_target_distances": "yes"}, "share_target_distances must be True or False, got 'yes'"),
     ({"substeps": 0}, r"substeps must be an integer in \[1, 1000\]")],
)
def test_bad_construction_raises_a_clear_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        WargameEnv(**kwargs)


@pytest.mark.parametrize("call", ["oracle_actions", "frame"])
def test_the_oracle_and_a_frame_before_reset_say_so(call):
    with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
        getattr(WargameEnv(), call)()


def test_complex_actions_and_nan_costs_are_refused():
    env = WargameEnv(seed=0)
    env.reset()
    with pytest.raises(TypeError, match="actions must be real numbers"):
        env.step(np.ones((1, 3, 3)) * 1j)
    with pytest.raises(ValueError, match="cost must not hold NaN"):
        env_wargame.min_cost_matching(np.full((1, 3, 3), np.nan))
    with pytest.raises(ValueError, match=r"cost must have shape \[E, N, N\]"):
        env_wargame.min_cost_matching(np.zeros((1, 3, 2)))


def test_step_before_reset_and_bad_placement_raise():
    env = WargameEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((1, 3, 3)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"xy must have shape \[1, 3, 2\]"):
        env.place(xy=np.zeros((3, 2)))
    state = env.xy.copy()
    for name, shape in [("xy", (1, 3, 2)), ("z", (1, 3)), ("targets", (1, 3, 2))]:
        with pytest.raises(ValueError, match=f"{name} must be finite"):
            env.place(**{name: np.full(shape, np.nan)})
    assert np.array_equal(env.xy, state)  # a refused placement changes nothing
    obs, rewards, *_ = env.step(np.zeros((1, 3, 3)))
    assert np.isfinite(obs).all() and np.isfinite(rewards).all()


def head_on(env, z):
    """Two UAVs 0.12 apart flying at each other for five steps: (total collisions, rewards, final
    xy)."""
    env.place(xy=[[[-0.06, 0.0], [0.06, 0.0]]], z=[z], vel=np.zeros((1, 2, 2)),
              targets=[[[-0.5, 0.5], [0.5, 0.5]]])
    push = np.array([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]])
    collisions, rewards = 0, []
    for _ in range(5):
        _, reward, _, _, info = env.step(push)
        collisions += int(info["collisions"][0])
        rewards.append(float(reward[0, 0]))
    return collisions, rewards, env.xy[0].copy()


def test_collision_at_equal_altitude_costs_beta():
    env = quiet_env()
    collisions, rewards, xy = head_on(env, z=[0.5, 0.55])
    assert collisions >= 1
    assert rewards[0] == pytest.approx(-env.beta)
    assert xy[0, 0] < xy[1, 0]  # pymunk kept them apart: no pass-through
    # beta is large enough that colliding is never better than any collision-free step
    assert env.beta >= env.num_agents * 2 * np.sqrt(2) * env.arena_half


def test_no_head_on_crossing_at_one_altitude_goes_through():
    """400 head-on crossings at top speed, sideways offsets below the radii sum: pymunk sees every
    contact before a UAV's centre gets inside the other's disc, and each one is a collision. (They
    may still slide around each other: the discs are frictionless.)"""
    crossings, radii_sum = 400, 2 * WargameEnv().uav_radius
    env = WargameEnv(num_agents=2, num_radars=0, num_envs=crossings, max_steps=12)
    env.reset(seed=0)
    offset = np.random.default_rng(0).uniform(0, radii_sum, crossings)
    xy = np.zeros((crossings, 2, 2))
    xy[:, 0, 0], xy[:, 1, 0], xy[:, 0, 1], xy[:, 1, 1] = -0.5, 0.5, -offset / 2, offset / 2
    vel = np.zeros((crossings, 2, 2))
    vel[:, 0, 0], vel[:, 1, 0] = env.max_speed, -env.max_speed
    env.place(xy=xy, z=np.full((crossings, 2), 0.5), vel=vel, targets=np.ones((crossings, 2, 2)))
    closest, space_step = np.full(crossings, np.inf), env.space.step

    def step_and_measure(dt):  # the gap at every substep, not only at a step's end
        space_step(dt)
        env._read_bodies()
        np.minimum(closest, np.linalg.norm(env.xy[:, 0] - env.xy[:, 1], axis=-1), out=closest)

    env.space.step = step_and_measure
    push = np.zeros((crossings, 2, 3))
    push[:, 0, 0], push[:, 1, 0] = 1.0, -1.0
    collided = np.zeros(crossings, dtype=bool)
    for _ in range(env.max_steps):
        _, _, _, _, info = env.step(push)
        collided |= info["collisions"] > 0
    assert closest.min() > radii_sum / 2
    assert collided.all()


def test_uavs_at_separated_altitudes_pass_over_each_other():
    env = quiet_env()
    collisions, rewards, xy = head_on(env, z=[0.1, 0.9])
    assert collisions == 0
    assert all(r > -2.0 for r in rewards)  # about the two targets' distances, far from -beta
    assert xy[0, 0] > xy[1, 0]  # they swapped sides: the contact was rejected


def test_reward_is_the_coverage_term_of_eq_10():
    env = quiet_env(num_agents=3)
    targets = np.array([[[0.0, 0.0], [0.5, 0.0], [-0.5, 0.5]]])
    # UAVs 0.1, 0.5 and ~1.0 from the targets
    xy = np.array([[[0.1, 0.0], [0.6, -0.5], [-0.4, -0.5]]])
    env.place(xy=xy, z=[[0.1, 0.4, 0.7]], vel=np.zeros((1, 3, 2)), targets=targets)
    _, rewards, _, _, _ = env.step(np.zeros((1, 3, 3)))
    distances = np.linalg.norm(targets[0][:, None] - env.xy[0][None], axis=-1)  # [target, uav]
    assert rewards[0, 0] == pytest.approx(-distances.min(axis=1).sum(), rel=1e-5)


def test_the_matching_reward_reads_each_target_to_its_matched_uav():
    """UAV 2 sits between targets 1 and 2, the nearest to both; UAVs 0 and 1 share target 0. The
    coverage reward prices targets 1 and 2 at 0.5 each; the matching gives UAV 2 one of them and
    UAV 1 (or 0) the other, so it prices the pair at 0.5 plus a crossing of the arena."""
    targets = np.array([[[0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]])
    xy = np.array([[[0.5, 0.5], [0.55, 0.5], [0.0, -0.5]]])
    rewards = {}
    for reward in ("coverage", "matching"):
        env = quiet_env(num_agents=3, reward=reward)
        env.place(xy=xy, z=[[0.1, 0.4, 0.7]], vel=np.zeros((1, 3, 2)), targets=targets)
        rewards[reward] = env.step(np.zeros((1, 3, 3)))[1][0, 0]
    distances = np.linalg.norm(targets[0][:, None] - env.xy[0][None], axis=-1)  # [target, uav]
    matched = min(sum(distances[t, u] for t, u in enumerate(uavs))
                  for uavs in itertools.permutations(range(3)))
    assert matched == pytest.approx(1.5 + 0.00125, abs=1e-3)  # by hand: 0 + 0.5 + 1.00125
    assert rewards["coverage"] - rewards["matching"] == pytest.approx(
        matched - distances.min(axis=1).sum(), rel=1e-5)


def test_radar_sees_high_flight_from_far_and_misses_low_flight():
    env = WargameEnv(num_agents=1, num_radars=1, seed=0)
    env.reset()
    obs, info = env.place(xy=[[[0.4, 0.0]]], z=[[env.z_max]], radars=[[[0.0, 0.0]]],
                          vel=np.zeros((1, 1, 2)))
    assert info["detected"][0, 0]
    radar_slot = 5 + env.target_slot_dim * env.k_targets + 4 * env.k_mates
    # dx, dy, sees me, present
    assert obs[0, 0, radar_slot : radar_slot + 4] == pytest.approx([-0.4, 0.0, 1.0, 1.0])
    obs, info = env.place(z=[[env.z_min]])
    assert not info["detected"][0, 0]
    # the UAV still sees the radar
    assert obs[0, 0, radar_slot + 2] == 0.0 and obs[0, 0, radar_slot + 3] == 1.0
    _, rewards_low, _, _, _ = env.step(np.zeros((1, 1, 3)))
    env.place(z=[[env.z_max]])
    _, rewards_high, _, _, _ = env.step(np.zeros((1, 1, 3)))
    assert rewards_high[0, 0] < rewards_low[0, 0]  # the detection penalty


@pytest.mark.parametrize("comm_neighbours", [2, 8])
def test_adjacency_links_each_uav_to_its_nearest_teammates_in_range(comm_neighbours):
    env = WargameEnv(num_agents=9, num_envs=3, seed=5, comm_neighbours=comm_neighbours)
    env.reset()
    for t in range(10):
        _, _, _, _, info = env.step(random_actions(env, t))
        pos = info["pos"].astype(np.float64)
        for e in range(3):
            for i in range(9):
                distance = {
                    j: np.hypot(*(pos[e, i, :2] - pos[e, j, :2])) for j in range(9) if j != i
                }
                in_range = sorted((d, j) for j, d in distance.items() if d < env.comm_range)
                heard = {j for _, j in in_range[:comm_neighbours]}
                assert set(np.flatnonzero(info["adj"][e, i])) == heard


def test_on_3_uavs_the_neighbour_cap_never_cuts_a_link():
    """So training on 3 UAVs sees the plain comm graph; a cap of 1 does cut links, so the comparison
    can fail."""

    def graphs(**kwargs):
        env = WargameEnv(num_agents=3, num_envs=64, seed=2, **kwargs)
        env.reset()
        return np.stack([env.step(random_actions(env, t))[4]["adj"] for t in range(10)])

    default, uncapped = graphs(), graphs(comm_neighbours=2**20)
    assert default.any() and np.array_equal(default, uncapped)
    assert not np.array_equal(graphs(comm_neighbours=1), uncapped)


def test_success_when_every_target_is_covered():
    env = quiet_env(num_agents=3)
    targets = np.array([[[0.0, 0.0], [0.5, 0.0], [-0.5, 0.5]]])
    _, info = env.place(xy=targets + 0.01, z=[[0.1, 0.4, 0.7]], targets=targets)
    assert info["success"][0] and info["at_goal"][0].all()
    xy = targets.copy()
    xy[0, 2] = [0.5, 0.05]  # two UAVs on the second target, none on the third
    _, info = env.place(xy=xy)
    assert not info["success"][0] and info["at_goal"][0].all()


def test_oracle_beats_random_by_a_wide_margin():
    for n in (3, 9):
        base = env_wargame.baselines(n, episodes=10)
        assert base["oracle"]["success_rate"] >= 0.9
        gap = base["oracle"]["team_return"] - base["random"]["team_return"]
        assert gap > 0.8 * abs(base["random"]["team_return"])


@pytest.mark.parametrize("world, random_return, oracle_return", [
    ({}, -179.44, 263.52), ({"reward": "eq10", "share_covered": False}, -188.31, -12.67)])
def test_baselines_are_held_fixed(world, random_return, oracle_return):
    """The world's difficulty is set once: these numbers move only when the world itself changes
    (the default world, and Eq. (10)'s as RESULTS.md of 2026-12-16 trained on)."""
    base = env_wargame.baselines(3, **world)
    assert base["random"]["team_return"] == pytest.approx(random_return, abs=0.01)
    assert base["oracle"]["team_return"] == pytest.approx(oracle_return, abs=0.01)
    assert base["oracle"]["success_rate"] == 1.0
    assert base["oracle"]["steps_to_goal_mean"] == pytest.approx(13.1, abs=0.05)
    assert env_wargame.normalized_score(base["oracle"]["team_return"], base) == pytest.approx(1.0)
    assert env_wargame.normalized_score(base["random"]["team_return"], base) == pytest.approx(0.0)


def test_rollout_counts_steps_to_goal():
    env = WargameEnv(num_agents=3, num_envs=4, max_steps=40)
    result = env_wargame.rollout(env, lambda obs, info: env.oracle_actions(), seed=2)
    summary = env_wargame.summarize(result)
    assert result["success"].all()
    assert ((1 <= result["steps_to_goal"]) & (result["steps_to_goal"] <= 40)).all()
    assert summary["steps_to_goal_mean"] == pytest.approx(result["steps_to_goal"].mean())
    assert len(summary["return_per_agent"]) == 3


def test_rollout_says_where_the_uavs_end():
    """The oracle parks a UAV on every target; random UAVs end far from them and still moving."""
    base = env_wargame.baselines(3)
    assert base["oracle"]["target_gap_at_end"] < 1e-3 and base["oracle"]["speed_at_end"] < 1e-3
    assert base["random"]["target_gap_at_end"] > 0.5 and base["random"]["speed_at_end"] > 0.3


def test_coverage_counts_the_targets_with_a_uav_on_them():
    """The oracle covers every target at the end and most of them on average over 100 steps; a
    random policy almost none. Coverage lies between 0 and 1 where success is all or nothing."""
    base = env_wargame.baselines(6)
    assert base["oracle"]["coverage_at_end"] == 1.0 and 0.5 < base["oracle"]["coverage_mean"] < 1
    assert base["random"]["coverage_at_end"] < 0.1 and base["random"]["coverage_mean"] < 0.1
    env = WargameEnv(num_agents=3, max_steps=2)
    targets = [[[0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]]

    def park_uav_0_on_target_0(obs, info):  # the others stay far from every target
        env.place(xy=[[[0.5, 0.5], [-0.9, 0.9], [0.0, 0.9]]], vel=np.zeros((1, 3, 2)),
                  targets=targets)
        return np.zeros((1, 3, 3), np.float32)

    result = env_wargame.rollout(env, park_uav_0_on_target_0, seed=0)
    assert result["coverage_at_end"][0] == pytest.approx(1 / 3)
    assert result["coverage_mean"][0] == pytest.approx(1 / 3)
    # the two targets left alone are 1.0 and sqrt(2) from the nearest UAV, the parked one
    gaps = env_wargame.summarize(result)["uncovered_gap_median"]
    assert gaps == pytest.approx((1.0 + np.sqrt(2)) / 2, abs=1e-3)
    assert base["oracle"]["uncovered_gap_median"] is None  # it leaves no target uncovered


def test_rollout_times_the_kth_target_and_the_flight_until_all_are_covered():
    """A scripted episode: UAV 0 lands on target 0 at step 1, UAV 2 flies to target 2 at step 2,
    UAV 1 to target 1 at step 3; the flight counts every move until then and none after."""
    env = WargameEnv(num_agents=3, max_steps=5)
    targets = [[[0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]]
    path = np.array([[[0.5, 0.5], [-0.9, 0.9], [0.0, 0.9]],  # after step 1
                     [[0.5, 0.5], [-0.9, 0.9], [0.5, -0.5]],  # 2
                     [[0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]],  # 3: every target covered
                     [[0.9, 0.9], [-0.5, -0.5], [0.5, -0.5]]])  # 4: flown after the goal
    start = []

    def follow_path(obs, info):  # teleports; zero velocity and thrust keep each UAV in place
        start.append(env.xy[0].copy())
        t = min(len(start), len(path)) - 1
        env.place(xy=path[None, t], vel=np.zeros((1, 3, 2)), targets=targets)
        return np.zeros((1, 3, 3), np.float32)

    result = env_wargame.rollout(env, follow_path, seed=0)
    assert result["steps_to_goal"][0] == 3
    assert result["kth_target_steps"][0].tolist() == [1, 2, 3]
    moves = np.linalg.norm(np.diff(np.concatenate([start[:1], path[:3]]), axis=0), axis=-1)
    assert result["flight_to_goal"][0] == pytest.approx(moves.sum())
    summary = env_wargame.summarize(result)
    assert summary["kth_target_steps_median"] == [1, 2, 3]
    assert summary["flight_to_goal_median"] == pytest.approx(moves.sum())


def test_the_kth_target_median_counts_the_episodes_that_never_get_there():
    """Of three episodes one covers a second target: the median second is never (None); both
    that cover a first count, at their steps, beside the one that never does."""
    steps = np.array([[2.0, 9.0], [4.0, np.nan], [np.nan, np.nan]])
    assert [env_wargame.median_counting_never(k) for k in steps.T] == [4.0, None]


def test_evaluation_times_the_oracle_on_the_same_episodes():
    """eval.json's oracle timing is the oracle's on the evaluation episodes: it takes its
    targets one after the other, the last by the step it covers them all."""
    stand_still = lambda: lambda obs, info: np.zeros((*obs.shape[:2], 3))
    stats, _ = env_wargame.evaluate(stand_still, 3, 8, 30)
    oracle = env_wargame.baselines(3, episodes=8, max_steps=30)["oracle"]
    assert stats["oracle"]["kth_target_steps_median"] == oracle["kth_target_steps_median"]
    kth = oracle["kth_target_steps_median"]
    assert kth == sorted(kth) and kth[-1] <= 30 and oracle["flight_to_goal_median"] > 0
    assert stats["flight_to_goal_median"] is None  # standing still covers nothing


@pytest.mark.parametrize("suffix", ["png", "gif"])
@pytest.mark.parametrize("report_every", [1, 3])
def test_render_episode_writes_a_picture(tmp_path, suffix, report_every):
    """Also where the targets come every 3 steps: the frames say at which steps (the picture
    marks where each UAV was then)."""
    env = WargameEnv(num_agents=3, max_steps=8, target_report_every=report_every)
    frames = env_wargame.rollout(env, lambda obs, info: env.oracle_actions(), seed=0,
                                 record_frames=True)["frames"]
    assert len(frames) == 9
    assert [f["reported"] for f in frames] == [t % report_every == 0 for t in range(9)]
    path = env_wargame.render_episode(frames, str(tmp_path / f"episode.{suffix}"))
    with open(path, "rb") as f:
        magic = f.read(4)
    assert magic == (b"\x89PNG" if suffix == "png" else b"GIF8")


def testmin_cost_matching_greedy_beyond_exact_size_is_a_permutation():
    cost = np.random.default_rng(0).uniform(size=(5, 9, 9))
    match = env_wargame.min_cost_matching(cost)
    assert (np.sort(match, axis=1) == np.arange(9)).all()
    exact = env_wargame.min_cost_matching(cost[:, :5, :5])
    brute = min(env_wargame._permutations(5), key=lambda p: cost[0, np.arange(5), p].sum())
    assert (exact[0] == brute).all()


def test_demo_prints_baselines_speed_and_writes_its_picture(tmp_path, capsys, monkeypatch):
    picture = tmp_path / "demo.png"
    argv = ["env_wargame.py", "--episodes", "4", "--picture", str(picture)]
    monkeypatch.setattr("sys.argv", argv)
    env_wargame._main()
    out = capsys.readouterr().out
    assert "oracle" in out and "random" in out and "env-steps/s" in out
    assert picture.is_file()


@pytest.mark.parametrize("flags, message", [
    (["--episodes", "0"], "--episodes must be in [1, 4096], got 0"),
    (["--episodes", "2", "--picture", "{tmp}/a-file/demo.png"], "cannot write the picture"),
    (["--episodes", "2", "--picture", "{tmp}"], "--picture {tmp} is a folder: give the picture's "
     "file name, e.g. {tmp}/env_demo.png"),
    (["--episodes", "2", "--picture", "{tmp}/demo.xyz"], "--picture {tmp}/demo.xyz: 'xyz' is not "
     "a picture format matplotlib writes (one of "),
    *[(["--episodes", "2", "--picture", name], f"--picture {name!r} names no picture file")
      for name in ("", "{tmp}/", ".png", "{tmp}/.gif")]])  # a hidden file, or none
def test_the_demo_refuses_bad_input_in_one_sentence(flags, message, tmp_path, capsys, monkeypatch):
    (tmp_path / "a-file").write_text("not a folder")
    monkeypatch.chdir(tmp_path)  # where a picture named '' or '.png' would have gone
    argv = ["env_wargame.py", *[f.replace("{tmp}", str(tmp_path)) for f in flags]]
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(SystemExit) as stop:
        env_wargame._main()
    err = capsys.readouterr().err
    message = message.replace("{tmp}", str(tmp_path))
    assert stop.value.code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == ["a-file"]


def test_a_picture_path_without_an_extension_is_written_as_the_png_it_says(tmp_path):
    env = WargameEnv(max_steps=3)
    frames = env_wargame.rollout(env, lambda obs, info: env.oracle_actions(), seed=0,
                                 record_frames=True)["frames"]
    assert env_wargame.render_episode(frames, str(tmp_path / "out")) == str(tmp_path / "out.png")
    assert os.listdir(tmp_path) == ["out.png"]


def test_an_interrupted_animation_leaves_no_file(tmp_path, monkeypatch):
    import matplotlib.animation

    def interrupted(self, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(matplotlib.animation.PillowWriter, "finish", interrupted)
    env = WargameEnv(max_steps=3)
    frames = env_wargame.rollout(env, lambda obs, info: env.oracle_actions(), seed=0,
                                 record_frames=True)["frames"]
    with pytest.raises(KeyboardInterrupt):
        env_wargame.render_episode(frames, str(tmp_path / "episode.gif"))
    assert os.listdir(tmp_path) == []


def test_a_rollout_asked_to_stop_ends_at_its_next_step():
    env, steps = WargameEnv(max_steps=50), []

    def act(obs, info):
        steps.append(obs)
        return env.oracle_actions()

    with pytest.raises(KeyboardInterrupt):
        env_wargame.rollout(env, act, seed=0, stop=lambda: len(steps) == 4)
    assert len(steps) == 4


# The reward's rules, held for both forms: Eq. (10) as printed and the coverage reward.
def reward_terms(env, seed=0, copies=256):
    """Random distance sums (up to the arena's largest), covered targets and detections [copies]."""
    rng = np.random.default_rng(seed)
    largest = env.num_agents * 2 * np.sqrt(2) * env.arena_half
    return (rng.uniform(0, largest, copies), rng.integers(0, env.num_agents + 1, copies),
            rng.integers(0, env.num_agents + 1, copies))


@pytest.mark.parametrize("num_agents", [3, 6, 9])
@pytest.mark.parametrize("reward", env_wargame.REWARDS)
def test_colliding_never_pays_better_than_not_colliding(reward, num_agents):
    env = WargameEnv(num_agents=num_agents, reward=reward)
    cost, covered, detected = reward_terms(env)
    calm = env.team_reward(cost, covered, np.zeros_like(cost), detected)
    for pairs in (1, 2, num_agents):
        crash = env.team_reward(cost, covered, np.full_like(cost, pairs), detected)
        assert (crash < calm).all()  # in the same state
        if reward == "eq10":  # and, as printed, at or below any distance without a collision
            largest = np.full_like(cost, env.num_agents * 2 * np.sqrt(2) * env.arena_half)
            assert (crash <= env.team_reward(largest, covered, np.zeros_like(cost), detected)).all()


@pytest.mark.parametrize("reward, pays", [("eq10", 0.0), ("coverage", 1.0)])
def test_covering_a_target_pays_what_the_distance_alone_does_not(reward, pays):
    """A UAV just inside the goal radius against just outside it: the coverage reward pays its
    bonus for the step, Eq. (10) only the 0.002 of distance (flat across the line success is
    measured at)."""
    rewards = []
    for gap in (0.099, 0.101):  # UAV 0 by its target, the other two on theirs, far apart
        env = quiet_env(num_agents=3, reward=reward)
        xy = [[[0.0, 0.0], [0.6, 0.6], [-0.6, 0.6]]]
        env.place(xy=xy, vel=np.zeros((1, 3, 2)), targets=[[[gap, 0.0], xy[0][1], xy[0][2]]])
        rewards.append(env.step(np.zeros((1, 3, 3)))[1][0, 0])
    assert rewards[0] - rewards[1] == pytest.approx(pays + 0.002, abs=1e-5)


def test_the_coverage_rewards_prices_do_not_grow_with_n():
    """Per target and per colliding pair, the coverage reward is the same at N = 3, 6 and 9: a
    target at the same place in an arena grown by sqrt(N / 3) costs the same, a pair the same."""
    per_target, per_pair = set(), set()
    for n in (3, 6, 9):
        env = WargameEnv(num_agents=n, reward="coverage")
        distance = 0.3 * np.sqrt(n / 3)  # each target 0.3 of the 3-UAV arena away
        calm = env.team_reward(np.array([n * distance]), 1, np.array([0]), 0)[0]
        crash = env.team_reward(np.array([n * distance]), 1, np.array([1]), 0)[0]
        per_target.add(round(float(calm - env.cover_bonus) / n, 9))
        per_pair.add(round(float(calm - crash), 9))
    assert per_target == {-0.3} and per_pair == {env.collision_price}


def test_an_unknown_reward_is_refused():
    with pytest.raises(ValueError, match="reward must be one of eq10, coverage, matching"):
        WargameEnv(reward="points")


def test_targets_are_reported_every_k_steps_and_nothing_else_is_hidden():
    """With target_report_every=3 the target slots are empty at steps 1, 2, 4, 5, ... and full at
    0, 3, 6; the rest of the observation, the rewards and the flight are the default world's, and
    info["critic_obs"] (what a centralised critic reads) is the default world's observation."""
    envs = [WargameEnv(num_agents=3, num_envs=4, seed=2, target_report_every=k) for k in (1, 3)]
    targets = slice(5, 5 + envs[0].target_slot_dim * envs[0].k_targets)
    rest = np.ones(envs[0].obs_dim, dtype=bool)
    rest[targets] = False
    (always, _), (reported, info) = (env.reset() for env in envs)
    for t in range(8):
        assert (reported[..., rest] == always[..., rest]).all()
        assert (info["critic_obs"] == always).all()
        if t % 3:
            assert (reported[..., targets] == 0).all(), t
        else:
            assert (reported[..., targets] == always[..., targets]).all(), t
            assert (always[..., targets] != 0).any()
        actions = random_actions(envs[0], seed=t)
        (always, r_always, *_), (reported, r_reported, _, _, info) = (env.step(actions)
                                                                      for env in envs)
        assert (r_always == r_reported).all()


def test_share_covered_lists_a_target_a_nearer_teammate_covers_last_and_flags_it():
    """UAVs 0 and 1 by target 0, UAV 0 nearer and inside the goal radius: UAV 1 sees target 0
    last and flagged, UAV 0 sees it first and unflagged; the flag widens each target slot."""
    env = quiet_env(num_agents=3, share_covered=True)
    targets = [[[0.0, 0.0], [0.5, 0.5], [-0.5, 0.5]]]
    obs, _ = env.place(xy=[[[0.05, 0.0], [0.12, 0.0], [-0.5, -0.6]]], targets=targets)
    slots = obs[0, :, 5:5 + 4 * env.k_targets].reshape(3, env.k_targets, 4)  # dx, dy, taken, 1
    assert env.obs_dim == quiet_env().obs_dim + env.k_targets
    assert slots[0, 0] == pytest.approx([-0.05, 0.0, 0.0, 1.0])
    assert slots[1, -1] == pytest.approx([-0.12, 0.0, 1.0, 1.0])
    assert (slots[1, :-1, 2] == 0).all() and (slots[..., 3] == 1).all()


def test_share_target_distances_says_how_near_the_nearest_teammate_is_and_how_many_are_nearer():
    """Each target slot of UAV i also holds min_{j != i} |p_j - g| and the count of j with
    |p_j - g| < |p_i - g|, capped at k_mates and divided by it, here checked against a loop over
    the UAVs, 4 UAVs and random places."""
    env = WargameEnv(num_agents=4, num_radars=0, num_envs=3, seed=0, share_target_distances=True)
    obs, _ = env.reset()
    assert env.obs_dim == WargameEnv().obs_dim + 2 * env.k_targets
    width = env.target_slot_dim  # dx, dy, taken, nearest teammate's distance, nearer ones, present
    slots = obs[:, :, 5:5 + width * env.k_targets].reshape(3, 4, env.k_targets, width)
    for e, i, k in itertools.product(range(3), range(4), range(env.k_targets)):
        target = env.xy[e, i] + slots[e, i, k, :2]
        dist = np.linalg.norm(env.xy[e] - target, axis=-1)  # every UAV's to that target
        others = [dist[j] for j in range(4) if j != i]
        nearer = sum(d < dist[i] for d in others)
        assert slots[e, i, k, 3] == pytest.approx(min(others), abs=1e-5)
        assert slots[e, i, k, 4] == pytest.approx(min(nearer, env.k_mates) / env.k_mates)
    assert (slots[..., 4] == 1).any() and (slots[..., 4] == 0).any()


def test_more_target_slots_hold_the_nearest_targets_and_are_empty_where_there_are_fewer():
    """k_targets=6 (--target-slots 6): on 3 UAVs the first 3 slots are the default observation's
    and the others empty (present 0); on 9 UAVs all 6 hold targets, each once, the nearest ones
    (the default world lists the targets a nearer teammate covers last)."""
    world = {"num_envs": 4, "seed": 3, "share_target_distances": True}
    default, six = WargameEnv(3, **world), WargameEnv(3, k_targets=6, **world)
    (obs, _), (wide, _) = default.reset(), six.reset()
    width = six.target_slot_dim
    slots = wide[..., 5:5 + 6 * width].reshape(4, 3, 6, width)
    assert (slots[..., :3, :].reshape(4, 3, -1) == obs[..., 5:5 + 3 * width]).all()
    assert (slots[..., 3:, :] == 0).all()
    assert (wide[..., 5 + 6 * width:] == obs[..., 5 + 3 * width:]).all()  # teammates, radars
    env = WargameEnv(9, k_targets=6, num_envs=4, seed=3, share_covered=False)
    obs, _ = env.reset()
    slots = obs[..., 5:5 + 6 * env.target_slot_dim].reshape(4, 9, 6, env.target_slot_dim)
    gaps = np.linalg.norm(env.targets[:, None] - env.xy[:, :, None], axis=-1)  # [E, uav, target]
    nearest = np.sort(gaps, axis=-1)[..., :6]
    assert np.allclose(np.linalg.norm(slots[..., :2], axis=-1), nearest, atol=1e-5)
    assert (slots[..., -1] == 1).all()

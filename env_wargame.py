"""A small 2.5D UAV-versus-radar world, simulated in pymunk 7.

The "3D wargame" of Wei et al. (2023), rebuilt small: N UAVs (attackers) must
spread out over N ground targets while M static radar stations (defenders)
watch the sky. Both sides detect each other: a radar sees a UAV inside a range
that grows with the UAV's altitude (a radar horizon: low flight hides), and a
UAV sees the radars inside its own sensor range.

pymunk simulates the horizontal plane: bodies, walls and contacts. The altitude
z of each UAV is integrated here in numpy: that is the ".5". Two UAVs only
collide when their altitudes are close (a `pre_solve` callback rejects the
contact otherwise), so a UAV can avoid a teammate by climbing over it.

Task: cooperative coverage, the cooperative navigation of MADDPG's particle
world. Any UAV may take any target. The reward is shared by all UAVs and read
per target; by default (`reward="coverage"`, the peers' way: MPE, InforMARL,
EPC) each thing is priced on its own, the same at every N:

    r = -sum_targets min_i |p_i - g_target| / sqrt(N / 3)   (horizontal distance)
        + cover_bonus * (targets a UAV is within goal_radius of)
        - collision_price * (colliding pairs) - detect_penalty * (UAVs a radar sees)

`reward="matching"` (EMP, Agarwal et al. 2019) reads each target's distance
to the UAV that the minimum-cost matching of UAVs to targets gives it, not to
the nearest: a UAV two share a target with is pulled to one nobody covers.

`reward="eq10"` is Eq. (10) of the paper as printed: -beta in a step with any
collision, else -sum_targets min_i |p_i - g_target|, the same detection term.
beta defaults to N times the arena's diagonal, the smallest value for which
colliding is never better than not colliding: a collision costs more as N grows
and being on a target pays nothing, so on many UAVs Eq. (10) asks them to stop
short of their targets.

By default (`share_covered=True`) each target slot flags a target that a nearer
teammate covers and lists such targets last, so a UAV sees the targets left.
With `share_target_distances=True` (Fair-MARL's occupancy idea) each slot also
holds the nearest teammate's distance to that target and how many teammates are
nearer to it than this UAV (capped at what 3 UAVs can count), as teammates would
broadcast them: a UAV can tell which targets a teammate is nearer to before it
arrives there. No UAV is told a target of its own.
With `k_targets` above 3 a UAV reads its k nearest targets: on 3 UAVs the slots past the third
are empty, so only a network that reads the slots as a set, attending over those present, can
use them (the transformer's `--target-tokens`, docs/scale.md).
With `target_report_every=k` the targets reach the observations only every k
steps (a reconnaissance update): a UAV must remember them; `info["critic_obs"]`
is each UAV's observation with its target slots filled at every step, what the
centralised critics may read in training (the same array as obs when k = 1); the oracle,
which sees every target, is a full-information bar.

The arena's side grows as sqrt(N / 3), so that the density of UAVs, targets and
radars is the same at N = 3, 6 and 9. Observations use only nearby things (the
3 nearest targets, the 2 nearest teammates and radars, zero-padded with a mask),
so obs_dim does not depend on N and one network can act for any number of UAVs.
Two teammates and two radars are what 3 UAVs have: a slot that is always empty
on 3 UAVs and filled on 9 would be an input the network never learnt to read
(a third teammate slot cost the zero-shot policy on 6 UAVs half its success).
For the same reason a UAV's comm graph links it to at most `comm_neighbours`
(2) teammates, the nearest within `comm_range`: on 3 UAVs it never has more, so
a graph network trained there meets no larger neighbourhood on 6 or 9.

    env = WargameEnv(num_agents=3, num_envs=16, seed=0)
    obs, info = env.reset()                      # obs [E, N, obs_dim] float32
    obs, rewards, terminated, truncated, info = env.step(actions)  # actions [E, N, 3]

The file reads top to bottom: the world (WargameEnv, its oracle), the evaluation
protocol that defines every score (rollout, summarize, baselines,
normalized_score, evaluate), the episode picture and the demo. Run
`python env_wargame.py` for the demo (baselines, a picture, env speed) and
`python env_wargame.py --benchmark` for the speed table.
"""

import argparse
import functools
import itertools
import math
import os
import sys
import time

import numpy as np
import pymunk
import pymunk.batch

PIXELS_PER_UNIT = 100.0
"""pymunk's default tolerances (collision slop 0.1) assume pixel units: a world unit is 100"""
UAV_COLLISION_TYPE = 1
EVAL_SEED = 1_000_003
"""seed of the fixed evaluation episodes; training runs seed their envs from small integers"""
REWARDS = ("eq10", "coverage", "matching")
"""the reward's forms: Eq. (10) as the paper prints it, one that pays for covering a target, and
that one with each target's distance read to the UAV the optimal matching gives it"""
EXACT_ASSIGNMENT_MAX_AGENTS = 6
"""the oracle matches UAVs to targets by trying all N! permutations up to this N; beyond, greedily,
then improved by pairwise swaps (a local optimum)"""
MAX_COPIES = 4096
"""the most copies of the world one Space holds: a reset rebuilds the Space, whose cost grows with
the square of the copies (docs/world.md)"""
MAX_AGENTS = 64
"""the most UAVs (and targets) a world holds: the observations and the oracle's matching grow
with N^2, a transformer critic's rows with N^3"""
MAX_STEPS = 10_000
"""the longest episode, so that every rollout ends (the paper's are 25 steps, evaluation's 100)"""
OPTIONS = {"reward": ("reward", "eq10"), "share_covered": ("share_covered", False),
           "share_target_distances": ("share_target_distances", False),
           "target_slots": ("k_targets", 3), "target_report_every": ("target_report_every", 1)}
"""the world's options, by the scripts' Args field that sets each: (WargameEnv's keyword, the
value the world had before the option existed, which an older checkpoint trained with). A script
sets those of its Args: the ladder's four the first two and the last; scale/'s all of them"""
OPTION_LIMITS = {"target_slots": MAX_AGENTS}
"""the largest value of an option that is a count"""
COUNT_LIMITS = {"num_envs": MAX_COPIES, "num_agents": MAX_AGENTS, "num_radars": MAX_AGENTS,
                "max_steps": MAX_STEPS, "substeps": 1000}
"""the largest of the world's counts that are bounded (the others are positive integers)"""
POSITIVE = ("arena_size", "uav_radius", "goal_radius", "max_speed", "max_accel", "climb_rate", "dt")
REAL_ARGUMENTS = (*POSITIVE, "comm_range", "sensor_range", "damping", "z_min", "z_max",
                  "z_separation", "radar_range_low", "radar_range_high", "detect_penalty",
                  "collision_price", "cover_bonus")
"""the world's arguments that are finite numbers: POSITIVE ones divide or scale, the others are at
least 0 (beta too, when given)"""


class WargameEnv:
    """`num_envs` copies of the world, stepped together in one pymunk Space.

    The copies lie side by side, far apart, so that one `space.step` advances
    all of them and `pymunk.batch` reads every body in one call. All copies
    reset together: episodes have a fixed horizon.
    """

    act_dim = 3
    """per UAV: thrust x, thrust y, climb rate, each in [-1, 1]"""
    own_dim = 5
    """the observation's first floats, the UAV's own x, y, z, vx, vy: its target slots follow"""

    def __init__(self, num_agents=3, num_radars=None, num_envs=1, max_steps=25, seed=None, *,
                 arena_size=1.0, comm_range=1.0, comm_neighbours=2, sensor_range=1.0,
                 k_targets=3, k_mates=2, k_radars=2, uav_radius=0.05, goal_radius=0.1,
                 max_speed=1.0, max_accel=4.0, damping=0.25, climb_rate=0.5, z_min=0.1,
                 z_max=1.0, z_separation=0.1, radar_range_low=0.2, radar_range_high=0.7,
                 detect_penalty=0.1, reward="coverage", beta=None, collision_price=2.0,
                 cover_bonus=1.0, share_covered=True, share_target_distances=False,
                 target_report_every=1, dt=0.1, substeps=None):
        given = locals()
        numbers = {name: given[name] for name in REAL_ARGUMENTS} | (
            {} if beta is None else {"beta": beta})
        for name, value in numbers.items():
            if not (isinstance(value, (int, float, np.integer, np.floating))
                    and not isinstance(value, bool) and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            if name in POSITIVE and not value > 0:
                raise ValueError(f"{name} must be positive, got {value!r}")
            if name not in POSITIVE and not value >= 0:
                raise ValueError(f"{name} must be non-negative, got {value!r}")
        if not damping <= 1:
            raise ValueError(f"damping must be in [0, 1] (the velocity lost per step), "
                             f"got {damping!r}")
        if not z_min < z_max:
            raise ValueError(f"z_min must be below z_max, got {z_min} and {z_max}")
        if substeps is None:
            # pymunk sees a contact only at a substep's end: two UAVs at top speed close by at most
            # half a radius per substep, so no centre ever gets inside the other's disc (with 2
            # substeps 30% of head-on crossings went through; tests/test_env.py has the probe)
            substeps = math.ceil(2 * max_speed * dt / (uav_radius / 2))
        if num_radars is None:
            num_radars = max(1, round(2 * num_agents / 3))  # 2 radars per 3 UAVs at every N
        counts = dict(num_agents=num_agents, num_radars=num_radars, num_envs=num_envs,
                      max_steps=max_steps, k_targets=k_targets, k_mates=k_mates,
                      k_radars=k_radars, comm_neighbours=comm_neighbours,
                      target_report_every=target_report_every, substeps=substeps)
        for name, value in counts.items():
            least, most = (0 if name == "num_radars" else 1), COUNT_LIMITS.get(name)
            if (not isinstance(value, (int, np.integer)) or isinstance(value, bool)
                    or value < least or (most and value > most)):
                within = f"in [{least}, {most}]" if most else "a positive integer"
                raise ValueError(f"{name} must be {'an integer ' * bool(most)}{within}, "
                                 f"got {value!r}")
        for name in ("share_covered", "share_target_distances"):
            if type(given[name]) is not bool:
                raise ValueError(f"{name} must be True or False, got {given[name]!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {', '.join(REWARDS)}, got {reward!r}")
        self.num_agents, self.num_radars = num_agents, num_radars
        self.num_envs, self.max_steps = num_envs, max_steps
        self.k_targets, self.k_mates, self.k_radars = k_targets, k_mates, k_radars
        self.arena_half = arena_size * math.sqrt(num_agents / 3)  # half the side; area grows with N
        self.comm_range, self.comm_neighbours = comm_range, comm_neighbours
        self.sensor_range = sensor_range
        self.uav_radius, self.goal_radius = uav_radius, goal_radius
        self.max_speed, self.max_accel, self.damping = max_speed, max_accel, damping
        self.climb_rate, self.z_min, self.z_max, self.z_separation = (climb_rate, z_min, z_max,
                                                                      z_separation)
        self.radar_range_low, self.radar_range_high = radar_range_low, radar_range_high
        self.detect_penalty, self.dt, self.substeps = detect_penalty, dt, substeps
        # colliding must never pay better than any outcome without one: beta >= the largest
        # distance sum
        self._diagonal = 2 * math.sqrt(2) * self.arena_half
        self.beta = num_agents * self._diagonal if beta is None else beta
        self.reward, self.collision_price, self.cover_bonus = reward, collision_price, cover_bonus
        self.share_covered, self.target_report_every = share_covered, target_report_every
        self.share_target_distances = share_target_distances
        self._distance_scale = math.sqrt(num_agents / 3)  # the arena's growth: 1 at N = 3
        # self (x, y, z, vx, vy) + k targets (dx, dy, [a nearer teammate covers it,] [the nearest
        #     teammate's distance to it, teammates nearer to it,] present)
        #     + k teammates (dx, dy, dz, present) + k radars (dx, dy, sees_me, present)
        self.target_slot_dim = 3 + share_covered + 2 * share_target_distances
        self.obs_dim = self.own_dim + self.target_slot_dim * k_targets + 4 * k_mates + 4 * k_radars
        self._agent_index = np.arange(num_agents)
        self._env_grid = np.arange(num_envs)[:, None, None]
        self._agent_grid = np.arange(num_agents)[None, :, None]
        self._not_self = np.broadcast_to(~np.eye(num_agents, dtype=bool),
                                         (num_envs, num_agents, num_agents))
        self._rng = np.random.default_rng(seed)
        self._t = None  # no episode yet: step() needs a reset() first

    # ------------------------------------------------------------------ episode
    def reset(self, seed=None):
        """Start a new episode in every copy. Returns obs [E, N, obs_dim] and info."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        E, N, M, rng = self.num_envs, self.num_agents, self.num_radars, self._rng
        margin = self.arena_half - 2 * self.uav_radius
        self.targets = rng.uniform(-margin, margin, (E, N, 2))
        self.radars = rng.uniform(-margin, margin, (E, M, 2))
        self.xy = self._spawn_apart(rng, margin)
        self.vel = np.zeros((E, N, 2))
        self.z = rng.uniform(self.z_min, self.z_max, (E, N))
        self._t = 0
        return self.place()

    def place(self, xy=None, z=None, vel=None, targets=None, radars=None):
        """Put the world into a chosen state (for lessons and tests); returns obs and info.

        Each argument, when given, replaces that part of the state: xy and vel [E, N, 2],
        z [E, N], targets [E, N, 2], radars [E, M, 2], in world units.
        """
        self._require_episode("place() edits a running episode")
        given = {name: np.array(value, dtype=np.float64) for name, value in
                 dict(xy=xy, z=z, vel=vel, targets=targets, radars=radars).items()
                 if value is not None}
        for name, value in given.items():  # all checked before any is set
            expected = getattr(self, name).shape
            if value.shape != expected:
                raise ValueError(f"{name} must have shape {list(expected)}, "
                                 f"got {list(value.shape)}")
            if not np.isfinite(value).all():
                raise ValueError(f"{name} must be finite, got NaN or inf")
        for name, value in given.items():
            setattr(self, name, value)
        self.z = np.clip(self.z, self.z_min, self.z_max)
        self._build_space()
        self._collisions = np.zeros(self.num_envs, dtype=np.int64)
        m = self._measure()
        info = self._info(m)
        obs, info["critic_obs"] = self._observe(m)
        return obs, info

    def step(self, actions):
        """Advance every copy by dt. actions: [num_envs, num_agents, 3] in [-1, 1] (clipped)."""
        if self._t is None or self._t >= self.max_steps:
            raise RuntimeError("call reset() first: no episode is running "
                               "(the horizon ends every episode)")
        actions = self._check_actions(actions)
        E, N = self.num_envs, self.num_agents
        # thrust with velocity damping and a speed cap, in numpy; pymunk then moves the bodies and
        # resolves their contacts
        vel = self.vel * (1.0 - self.damping) + actions[..., :2] * (self.max_accel * self.dt)
        speed = np.linalg.norm(vel, axis=-1, keepdims=True)
        vel *= np.minimum(1.0, self.max_speed / np.maximum(speed, 1e-12))
        self._velocity_records[: E * N] = vel.reshape(E * N, 2) * PIXELS_PER_UNIT
        self._write_buffer.set_float_buf(self._velocity_records)
        pymunk.batch.set_space_bodies(self.space, pymunk.batch.BodyFields.VELOCITY,
                                      self._write_buffer)
        climb = actions[..., 2] * (self.climb_rate * self.dt)
        self.z = np.clip(self.z + climb, self.z_min, self.z_max)
        self._colliding_pairs.clear()
        for _ in range(self.substeps):
            self.space.step(self.dt / self.substeps)
        self._read_bodies()
        self._collisions = np.zeros(E, dtype=np.int64)
        if self._colliding_pairs:  # pairs are flat UAV indices e * N + i; count them per env copy
            np.add.at(self._collisions, np.array([a for a, _ in self._colliding_pairs]) // N, 1)
        self._t += 1

        m = self._measure()
        info = self._info(m)
        # E_c read per target: the distance from each target to its nearest UAV (or its matched)
        if self.reward == "matching":
            match = min_cost_matching(m["target_dist"])[..., None]  # [E, N, 1]: target of each UAV
            coverage_cost = np.take_along_axis(m["target_dist"], match, axis=2).sum(axis=(1, 2))
        else:
            coverage_cost = m["target_dist"].min(axis=1).sum(axis=-1)
        covered = (m["target_dist"] < self.goal_radius).any(axis=1).sum(axis=-1)
        team_reward = self.team_reward(coverage_cost, covered, self._collisions,
                                       info["detected"].sum(axis=-1))
        rewards = np.repeat(team_reward[:, None], N, axis=1).astype(np.float32)  # shared by all
        terminated = np.zeros(E, dtype=bool)  # a time limit is not a terminal state
        truncated = np.full(E, self._t >= self.max_steps)
        obs, info["critic_obs"] = self._observe(m)
        return obs, rewards, terminated, truncated, info

    def team_reward(self, coverage_cost, covered, collisions, detected):
        """The shared reward of each copy [E] from its distance sum, covered targets, colliding
        pairs and UAVs seen by a radar this step."""
        if self.reward == "eq10":  # as printed: a step with a collision costs beta, nothing else
            team_reward = np.where(collisions > 0, -self.beta, -coverage_cost)  # Eq. (10)
        else:  # "coverage", "matching": each term per target or per pair, the scale of 3 UAVs
            team_reward = (-coverage_cost / self._distance_scale + self.cover_bonus * covered
                           - self.collision_price * collisions)
        return team_reward - self.detect_penalty * detected

    # ------------------------------------------------------------------ physics
    def _spawn_apart(self, rng, margin):
        """UAV positions [E, N, 2], at least 4 radii apart so no episode starts in contact."""
        E, N = self.num_envs, self.num_agents
        xy = rng.uniform(-margin, margin, (E, N, 2))
        for _ in range(1000):
            dist = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
            too_close = np.triu(dist < 4 * self.uav_radius, k=1).any(axis=1)  # the later of a pair
            if not too_close.any():
                return xy
            xy[too_close] = rng.uniform(-margin, margin, (int(too_close.sum()), 2))
        raise ValueError(f"cannot place {N} UAVs apart in an arena of half-side "
                         f"{self.arena_half:.2f}: too crowded")

    def _build_space(self):
        """A fresh Space each episode: no contact cache carries over, so a seed fixes the
        trajectory bit for bit."""
        E, N, half = self.num_envs, self.num_agents, self.arena_half * PIXELS_PER_UNIT
        self.space = space = pymunk.Space()
        self._offsets = np.zeros((E, 1, 2))
        self._offsets[:, 0, 0] = np.arange(E) * 3 * half  # copies side by side, a full arena apart
        radius = self.uav_radius * PIXELS_PER_UNIT
        flat_xy = ((self.xy + self._offsets) * PIXELS_PER_UNIT).reshape(E * N, 2)
        for index, (x, y) in enumerate(flat_xy):
            body = pymunk.Body(1.0, float("inf"))  # no rotation: a UAV's heading does not matter
            body.position = (float(x), float(y))
            shape = pymunk.Circle(body, radius)
            shape.collision_type, shape.elasticity, shape.friction = UAV_COLLISION_TYPE, 0.0, 0.0
            shape.uav_index = index  # flat index e * N + i, read by the collision callback
            space.add(body, shape)
        corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
        for e in range(E):
            ox = float(self._offsets[e, 0, 0] * PIXELS_PER_UNIT)
            for (ax, ay), (bx, by) in zip(corners, corners[1:] + corners[:1]):
                space.add(pymunk.Segment(space.static_body, (ax + ox, ay), (bx + ox, by), 1.0))
        space.on_collision(UAV_COLLISION_TYPE, UAV_COLLISION_TYPE, pre_solve=self._on_uav_contact)
        self._colliding_pairs = set()
        # pymunk.batch lists the dynamic bodies in insertion order, then the static body once it
        # has shapes
        self._read_buffer, self._write_buffer = pymunk.batch.Buffer(), pymunk.batch.Buffer()
        self._velocity_records = np.zeros((E * N + 1, 2))

    def _on_uav_contact(self, arbiter, space, data):
        """Two UAVs touch in the plane: a collision only if their altitudes are close, else they
        pass over each other."""
        a, b = (shape.uav_index for shape in arbiter.shapes)
        z = self.z.reshape(-1)
        if abs(z[a] - z[b]) >= self.z_separation:
            arbiter.process_collision = False
        else:
            self._colliding_pairs.add((min(a, b), max(a, b)))

    def _read_bodies(self):
        E, N = self.num_envs, self.num_agents
        self._read_buffer.clear()
        fields = pymunk.batch.BodyFields.POSITION | pymunk.batch.BodyFields.VELOCITY
        pymunk.batch.get_space_bodies(self.space, fields, self._read_buffer)
        records = np.frombuffer(self._read_buffer.float_buf(), dtype=np.float64)
        records = records.reshape(-1, 4)[: E * N].reshape(E, N, 4) / PIXELS_PER_UNIT
        self.xy = records[..., :2] - self._offsets
        self.vel = records[..., 2:].copy()

    # ------------------------------------------------------------------ views
    def _measure(self):
        """Offsets and distances from every UAV to everything it may see, computed once a step."""
        to_mate = np.concatenate([self.xy[:, None] - self.xy[:, :, None],
                                  (self.z[:, None] - self.z[:, :, None])[..., None]], axis=-1)
        m = {"to_target": self.targets[:, None] - self.xy[:, :, None],  # [E, N, N targets, 2]
             "to_mate": to_mate,  # [E, N, N, 3]: dx, dy, dz
             "to_radar": self.radars[:, None] - self.xy[:, :, None]}  # [E, N, M, 2]
        for name in ("target", "mate", "radar"):
            offset = m[f"to_{name}"]
            m[f"{name}_dist"] = np.sqrt(offset[..., 0] ** 2 + offset[..., 1] ** 2)  # horizontal
        height = (self.z - self.z_min) / (self.z_max - self.z_min)  # [E, N]
        # how far a radar sees each UAV grows linearly with its altitude (the radar horizon)
        radar_range = self.radar_range_low + (self.radar_range_high - self.radar_range_low) * height
        m["height"] = height
        m["seen_by_radar"] = m["radar_dist"] < radar_range[..., None]  # [E, N, M]
        return m

    def _info(self, m):
        adj = m["mate_dist"] < self.comm_range
        adj[:, self._agent_index, self._agent_index] = False  # no self-loops
        if self.comm_neighbours < self.num_agents - 1:  # keep each UAV's nearest links only
            by_distance = np.argsort(np.where(adj, m["mate_dist"], np.inf), axis=-1)
            kept = np.zeros_like(adj)
            np.put_along_axis(kept, by_distance[..., : self.comm_neighbours], True, axis=-1)
            adj &= kept  # adj[e, i, j]: UAV i hears UAV j (no longer symmetric)
        covering = m["target_dist"] < self.goal_radius  # [E, uav, target]
        at_goal, success = covering.any(axis=2), covering.any(axis=1).all(axis=-1)
        pos = np.concatenate([self.xy, self.z[..., None]], axis=-1).astype(np.float32)
        return {"adj": adj, "pos": pos, "collisions": self._collisions.copy(),
                "detected": m["seen_by_radar"].any(axis=-1), "at_goal": at_goal, "success": success}

    def _observe(self, m):
        """What each UAV sees [E, N, obs_dim], and the same with its target slots filled whether or
        not the targets were reported this step (critic_obs)."""
        E, N = self.num_envs, self.num_agents
        own = np.concatenate([self.xy / self.arena_half, m["height"][..., None],
                              self.vel / self.max_speed], axis=-1)
        dist = m["target_dist"]  # [E, uav, target]
        if self.share_covered or self.share_target_distances:  # O(N^3): only where it is read
            nearer = dist[:, None] < dist[:, :, None]  # [E, i, j, target]: j nearer to it than i
        slot, order_by = [m["to_target"]], dist
        if self.share_covered:  # targets a nearer teammate covers go last, flagged
            taken = ((dist < self.goal_radius)[:, None] & nearer).any(axis=2)  # [E, i, target]
            slot.append(taken[..., None])
            order_by = dist + 2 * self._diagonal * taken
        if self.share_target_distances:  # who else heads for it: what the teammates broadcast
            others = np.where(self._not_self[..., None], dist[:, None], self._diagonal)
            # capped at k_mates, what 3 UAVs can count, so that 20 UAVs read no unseen value
            rank = np.minimum(nearer.sum(axis=2), self.k_mates) / self.k_mates  # [E, i, target]
            slot += [others.min(axis=2)[..., None], rank[..., None]]
        targets = self._nearest(np.concatenate(slot, axis=-1), order_by,
                                np.ones((E, N, N), dtype=bool), self.k_targets)
        mates = self._nearest(m["to_mate"], m["mate_dist"], self._not_self, self.k_mates)
        to_radar = np.concatenate([m["to_radar"], m["seen_by_radar"][..., None]], axis=-1)
        in_range = m["radar_dist"] < self.sensor_range
        radars = self._nearest(to_radar, m["radar_dist"], in_range, self.k_radars)
        parts = [own, targets.reshape(E, N, -1), mates.reshape(E, N, -1), radars.reshape(E, N, -1)]
        full = np.concatenate(parts, axis=-1).astype(np.float32)
        if self._t % self.target_report_every == 0:
            return full, full
        seen = full.copy()  # no reconnaissance report this step: the target slots are empty
        seen[..., self.own_dim:self.own_dim + targets[0, 0].size] = 0.0
        return seen, full

    def _nearest(self, offsets, dist, valid, k):
        """The k nearest valid entries, zero-padded: offsets [E, N, C, D] -> [E, N, k, D + 1],
        the last column 1 where an entry is present."""
        E, N, C, D = offsets.shape
        if C < k:
            offsets = np.concatenate([offsets, np.zeros((E, N, k - C, D))], axis=2)
            dist = np.concatenate([dist, np.zeros((E, N, k - C))], axis=2)
            valid = np.concatenate([valid, np.zeros((E, N, k - C), dtype=bool)], axis=2)
        order = np.argsort(np.where(valid, dist, np.inf), axis=-1, kind="stable")[..., :k]
        present = valid[self._env_grid, self._agent_grid, order][..., None]  # [E, N, k, 1]
        nearest = offsets[self._env_grid, self._agent_grid, order] * present
        return np.concatenate([nearest, present], axis=-1)

    def _require_episode(self, why):
        """Methods that read the episode's state raise this sentence before the first reset()."""
        if self._t is None:
            raise RuntimeError(f"call reset() first: {why}")

    def _check_actions(self, actions):
        expected = (self.num_envs, self.num_agents, self.act_dim)
        if np.iscomplexobj(actions):
            raise TypeError("actions must be real numbers, got complex ones")
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != expected:
            raise ValueError(f"actions must have shape [num_envs, num_agents, 3] = "
                             f"{list(expected)}, got {list(actions.shape)}")
        if not np.isfinite(actions).all():
            raise ValueError(f"actions of shape {list(expected)} must be finite, got NaN or inf")
        return np.clip(actions, -1.0, 1.0)

    # ------------------------------------------------------------------ the oracle and pictures
    def oracle_actions(self, assign=None):
        """A scripted controller with full knowledge: [E, N, 3] float32.

        Each step it matches UAVs to targets (minimum total distance: exact up to
        EXACT_ASSIGNMENT_MAX_AGENTS UAVs, greedy with pairwise swaps beyond),
        flies to the matched target with a velocity-tracking controller, keeps
        low to stay under the radar horizon, and stacks UAVs that close in on
        each other at separate altitudes. assign(distances [E, N, targets]) -> [E, N],
        min_cost_matching by default, replaces the matching (benchmarking/planners.py).
        """
        self._require_episode("the oracle acts in a running episode")
        assign = assign or min_cost_matching
        match = assign(self._measure()["target_dist"])  # [E, N] target of each UAV
        goal = np.take_along_axis(self.targets, match[..., None], axis=1)
        offset = goal - self.xy
        dist = np.linalg.norm(offset, axis=-1, keepdims=True)
        desired_speed = np.minimum(self.max_speed, 2.5 * dist)  # slows down within 0.4 of the goal
        desired_vel = offset / np.maximum(dist, 1e-9) * desired_speed
        # the thrust that reaches desired_vel in one step, damping included
        thrust = (desired_vel - self.vel * (1.0 - self.damping)) / (self.max_accel * self.dt)
        # altitude: the lowest free layer, a UAV counting the teammates of lower index near it
        near = np.linalg.norm(self.xy[:, :, None] - self.xy[:, None], axis=-1) < 0.5
        layer = np.tril(near, k=-1).sum(axis=-1)
        desired_z = np.minimum(self.z_min + 1.5 * self.z_separation * layer, self.z_max)
        climb = (desired_z - self.z) / (self.climb_rate * self.dt)
        actions = np.concatenate([thrust, climb[..., None]], axis=-1)
        return np.clip(actions, -1.0, 1.0).astype(np.float32)

    def frame(self, env_index=0):
        """A snapshot of one copy for `render_episode` (reported: the targets are in obs now)."""
        self._require_episode("a frame shows a running episode")
        if not (isinstance(env_index, (int, np.integer)) and 0 <= env_index < self.num_envs):
            raise ValueError(f"env_index must be an integer in [0, {self.num_envs}), "
                             f"got {env_index!r}")
        e, reported = env_index, self._t % self.target_report_every == 0
        return {"pos": np.concatenate([self.xy[e], self.z[e, :, None]], axis=-1),
                "targets": self.targets[e].copy(), "radars": self.radars[e].copy(),
                "arena_half": self.arena_half, "z_range": (self.z_min, self.z_max),
                "radar_ranges": (self.radar_range_low, self.radar_range_high),
                "goal_radius": self.goal_radius, "reported": reported}


@functools.lru_cache(maxsize=None)
def _permutations(n):
    return np.array(list(itertools.permutations(range(n))))


def min_cost_matching(cost):
    """cost [E, N, T] (T == N) -> [E, N] column for each row, minimising the total cost."""
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 3 or cost.shape[1] != cost.shape[2]:
        raise ValueError(f"cost must have shape [E, N, N], got {list(cost.shape)}")
    if np.isnan(cost).any():
        raise ValueError("cost must not hold NaN: no matching minimises it")
    E, N, _ = cost.shape
    rows = np.arange(N)
    if N <= EXACT_ASSIGNMENT_MAX_AGENTS:
        perms = _permutations(N)  # [P, N]
        totals = cost[:, rows, perms].sum(axis=-1)  # [E, P]
        return perms[totals.argmin(axis=1)]
    match = np.zeros((E, N), dtype=np.int64)
    remaining = cost.copy()
    envs = np.arange(E)
    for _ in range(N):  # greedy: take the cheapest pair left
        row, col = np.divmod(remaining.reshape(E, -1).argmin(axis=1), N)
        match[envs, row] = col
        remaining[envs, row, :] = np.inf
        remaining[envs, :, col] = np.inf
    for _ in range(2):  # then swap the targets of any two UAVs where that lowers the total
        for i, j in itertools.combinations(range(N), 2):
            mi, mj = match[:, i], match[:, j]
            gain = cost[envs, i, mi] + cost[envs, j, mj] - cost[envs, i, mj] - cost[envs, j, mi]
            swap = gain > 1e-12
            match[swap, i], match[swap, j] = mj[swap], mi[swap]
    return match


# ---------------------------------------------------------------------- the evaluation protocol
def rollout(env, act_fn, seed, record_frames=False, stop=None):
    """Run one episode in every copy of `env`, seeded, with act_fn(obs, info) -> actions [E, N, 3].
    stop(), when given, is asked before every step; once it says True the rollout raises
    KeyboardInterrupt there, outside pymunk's callbacks, which would swallow it.

    Returns per-episode arrays: team_return [E] (the sum over steps of the shared
    reward), return_per_agent [E, N], success [E] (every target covered at some
    step), steps_to_goal [E] (first such step, NaN if never), collisions [E] and
    detections [E] (summed over steps); where the episode ends: target_gap_at_end
    [E, N] (each target to its nearest UAV) and speed_at_end [E, N] (each UAV,
    units/s), which tell a policy that settles on the targets from one that
    circles them; coverage_at_end [E] and coverage_mean [E], the fraction of
    targets with a UAV inside the goal radius at the last step and on average
    over the steps (success is all or nothing, coverage shows how close a policy
    for many UAVs comes); uncovered_gap_at_end [E, N], the gap of each target no
    UAV covers at the last step (NaN where one does), which tells a policy that
    stops just short of its targets from one that leaves some alone;
    kth_target_steps [E, N], column k - 1 the step by which k targets have each
    been covered at least once (NaN if never), and flight_to_goal [E], the
    horizontal distance all UAVs flew until every target was covered (NaN if
    never), which tell a team that splits the targets from one that sends a UAV
    across the arena for the last; with record_frames, the frames of copy 0.
    """
    obs, info = env.reset(seed=seed)
    E, N = env.num_envs, env.num_agents
    returns = np.zeros((E, N))
    steps_to_goal = np.full(E, np.nan)
    collisions, detections, coverage_sum = np.zeros(E), np.zeros(E), np.zeros(E)
    first_covered, flight = np.full((E, N), np.nan), np.zeros(E)  # [E, target], [E]
    frames = [env.frame()] if record_frames else []
    for t in range(1, env.max_steps + 1):
        if stop and stop():
            raise KeyboardInterrupt
        xy_before = env.xy
        obs, rewards, terminated, truncated, info = env.step(act_fn(obs, info))
        returns += rewards
        flight += np.isnan(steps_to_goal) * np.linalg.norm(env.xy - xy_before, axis=-1).sum(-1)
        steps_to_goal[np.isnan(steps_to_goal) & info["success"]] = t
        collisions += info["collisions"]
        detections += info["detected"].sum(axis=-1)
        target_gap = np.linalg.norm(env.targets[:, None] - info["pos"][:, :, None, :2], axis=-1)
        target_gap = target_gap.min(axis=1)  # [E, target]: to the nearest UAV
        covered = target_gap < env.goal_radius  # [E, target]; after the loop: at the last step
        coverage_sum += covered.mean(axis=-1)
        first_covered[np.isnan(first_covered) & covered] = t
        if record_frames:
            frames.append(env.frame())
    return {"team_return": returns[:, 0], "return_per_agent": returns,
            "success": ~np.isnan(steps_to_goal), "steps_to_goal": steps_to_goal,
            "collisions": collisions, "detections": detections,
            "target_gap_at_end": target_gap, "speed_at_end": np.linalg.norm(env.vel, axis=-1),
            "coverage_at_end": covered.mean(axis=-1), "coverage_mean": coverage_sum / env.max_steps,
            "uncovered_gap_at_end": np.where(covered, np.nan, target_gap),
            "kth_target_steps": np.sort(first_covered, axis=1),  # NaN sorts last
            "flight_to_goal": np.where(np.isnan(steps_to_goal), np.nan, flight), "frames": frames}


def summarize(result):
    """Means over episodes of a rollout, in the keys that eval.json uses. The k-th target's step
    is a median over every episode, one that never covers k targets counting as never: None once
    half of them do not; the flight's is over the episodes that covered every target."""
    reached = result["steps_to_goal"][result["success"]]
    means = {key: float(result[key].mean()) for key in (
        "collisions", "detections", "target_gap_at_end", "speed_at_end", "coverage_at_end",
        "coverage_mean")}
    return {"episodes": int(result["team_return"].shape[0]),
            "return_per_agent": [float(r) for r in result["return_per_agent"].mean(axis=0)],
            "team_return": float(result["team_return"].mean()),
            "success_rate": float(result["success"].mean()),
            "steps_to_goal_mean": float(reached.mean()) if reached.size else None,
            "steps_to_goal_std": float(reached.std()) if reached.size else None,
            **means, "uncovered_gap_median": median_or_none(result["uncovered_gap_at_end"]),
            "kth_target_steps_median": [median_counting_never(steps)
                                        for steps in result["kth_target_steps"].T],
            "flight_to_goal_median": median_or_none(result["flight_to_goal"])}


def median_or_none(values):
    """The median of the values that are not NaN, None when there are none (JSON has no NaN)."""
    values = values[~np.isnan(values)]
    return float(np.median(values)) if values.size else None


def median_counting_never(steps):
    """The median of steps [episodes] where NaN is never (after every step), None if never."""
    median = float(np.median(np.where(np.isnan(steps), np.inf, steps)))
    return median if math.isfinite(median) else None


_baselines = {}  # baselines() of each world and budget, computed once a process


def baselines(num_agents, episodes=100, max_steps=100, seed=EVAL_SEED, stop=None, **env_kwargs):
    """Summaries of the uniform random policy and the oracle on the fixed evaluation episodes
    (stop: as rollout's)."""
    key = (num_agents, episodes, max_steps, seed, tuple(sorted(env_kwargs.items())))
    if key not in _baselines:
        env = WargameEnv(num_agents=num_agents, num_envs=episodes, max_steps=max_steps,
                         **env_kwargs)
        rng = np.random.default_rng(seed)
        random_result = rollout(env, lambda obs, info: rng.uniform(-1, 1, (episodes, num_agents,
                                                                           3)), seed, stop=stop)
        oracle_result = rollout(env, lambda obs, info: env.oracle_actions(), seed, stop=stop)
        _baselines[key] = {"random": summarize(random_result), "oracle": summarize(oracle_result)}
    return _baselines[key]


def normalized_score(team_return, base):
    """(R - R_random) / (R_oracle - R_random): 0 is the random policy, 1 the oracle."""
    random_return, oracle_return = base["random"]["team_return"], base["oracle"]["team_return"]
    return (team_return - random_return) / (oracle_return - random_return)


def evaluate(policy_factory, num_agents, episodes, max_steps, record_frames=False, stop=None,
             **env_kwargs):
    """What every script's eval.json holds for one UAV count, and copy 0's frames: noise-free
    episodes on EVAL_SEED (never a training seed), scored against the baselines on the same world
    (env_kwargs), and the decision time. policy_factory() gives a fresh act_fn(obs, info), so a
    recurrent policy starts each rollout from a zero state. stop: as rollout's, for every rollout
    here."""
    env = WargameEnv(num_agents=num_agents, num_envs=episodes, max_steps=max_steps, **env_kwargs)
    result = rollout(env, policy_factory(), EVAL_SEED, record_frames=record_frames, stop=stop)
    stats = {"num_agents": num_agents, **summarize(result)}
    base = baselines(num_agents, episodes=episodes, max_steps=max_steps, stop=stop, **env_kwargs)
    stats["normalized_score"] = float(normalized_score(stats["team_return"], base))
    stats["baseline_team_return"] = {name: b["team_return"] for name, b in base.items()}
    stats["oracle"] = {key: base["oracle"][key]  # the same episodes, the matching's timing
                       for key in ("kth_target_steps_median", "flight_to_goal_median")}
    stats["decision_ms"] = decision_ms(policy_factory(), num_agents, max_steps, stop=stop,
                                       **env_kwargs)
    return stats, result["frames"]


def decision_ms(act_fn, num_agents, steps, stop=None, **env_kwargs):
    """Mean wall time of one decision for all UAVs of one env (a batch of one), as in the paper's
    Table 1."""
    env = WargameEnv(num_agents=num_agents, num_envs=1, max_steps=steps, **env_kwargs)
    timings = []

    def timed(obs, info):
        start = time.perf_counter()
        actions = act_fn(obs, info)
        timings.append(time.perf_counter() - start)
        return actions

    rollout(env, timed, EVAL_SEED, stop=stop)
    return 1000 * float(np.mean(timings[1:] or timings))  # the first call pays torch's warm-up


# ---------------------------------------------------------------------- the episode picture
def render_episode(frames, path, title=None):
    """A top-down picture of one episode (PNG), or an animation when `path` ends in .gif; a path
    without an extension gets .png. Returns the path written: written whole under a temporary
    name, then renamed, so that an interrupted animation leaves no partial file behind.

    Paths are coloured by altitude; radars show the ranges at which they see a
    UAV flying lowest (solid) and highest (dashed); targets carry their goal radius.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    first = frames[0]
    half, (z_lo, z_hi), (r_lo, r_hi) = first["arena_half"], first["z_range"], first["radar_ranges"]
    pos = np.stack([f["pos"] for f in frames])  # [T, N, 3]
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal")
    fig.suptitle(title or f"{pos.shape[1]} UAVs, {len(frames) - 1} steps")  # clear of the bar
    for x, y in first["radars"]:
        ax.add_patch(plt.Circle((x, y), r_lo, color="tab:red", alpha=0.15))
        ax.add_patch(plt.Circle((x, y), r_hi, color="tab:red", fill=False, linestyle="--",
                                alpha=0.5))
        ax.plot(x, y, "^", color="tab:red", markersize=9)
    for x, y in first["targets"]:
        ax.add_patch(plt.Circle((x, y), first["goal_radius"], color="tab:green", alpha=0.3))
        ax.plot(x, y, "x", color="tab:green")
    norm = plt.Normalize(z_lo, z_hi)
    segments = np.stack([pos[:-1, :, :2], pos[1:, :, :2]], axis=2)  # [T - 1, N, 2 ends, 2]
    segments = segments.transpose(1, 0, 2, 3).reshape(-1, 2, 2)  # UAV by UAV
    heights = 0.5 * (pos[:-1, :, 2] + pos[1:, :, 2]).T.reshape(-1)
    lines = ax.add_collection(LineCollection(segments, cmap="viridis", norm=norm, linewidths=2))
    lines.set_array(heights)
    fig.colorbar(lines, ax=ax, label="altitude z")
    dots = ax.scatter(pos[-1, :, 0], pos[-1, :, 1], c=pos[-1, :, 2], cmap="viridis", norm=norm,
                      edgecolors="black", zorder=3)
    reported = [t for t, f in enumerate(frames) if f["reported"]]
    if len(reported) < len(frames):  # targets reported every k steps: where each UAV got them
        ax.scatter(*pos[reported, :, :2].reshape(-1, 2).T, s=60, facecolors="none", zorder=4,
                   edgecolors="tab:green", label="targets reported")
        ax.legend(loc="lower left", fontsize=8)
    root, extension = os.path.splitext(path)
    path = path if extension else path + ".png"
    temporary = f"{root}.tmp{extension or '.png'}"  # matplotlib reads the format off the name
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    try:
        _draw(fig, temporary, frames, pos, segments, heights, lines, dots)
        os.replace(temporary, path)
    finally:
        plt.close(fig)
        if os.path.exists(temporary):
            os.remove(temporary)
    return path


def _draw(fig, path, frames, pos, segments, heights, lines, dots):
    """render_episode's file: the figure as it is, or its animation step by step for a .gif."""
    if path.endswith(".gif"):
        from matplotlib.animation import FuncAnimation, PillowWriter

        def draw(t):
            lines.set_segments(segments.reshape(pos.shape[1], -1, 2, 2)[:, :t].reshape(-1, 2, 2))
            lines.set_array(heights.reshape(pos.shape[1], -1)[:, :t].reshape(-1))
            dots.set_offsets(pos[t, :, :2])
            dots.set_array(pos[t, :, 2])
            return lines, dots

        shown = range(0, len(frames), max(1, len(frames) // 50))  # ~50 frames: quick to write
        animation = FuncAnimation(fig, draw, frames=shown, blit=False)
        animation.save(path, writer=PillowWriter(fps=8), dpi=60)
    else:
        fig.savefig(path, dpi=100, bbox_inches="tight")


# ---------------------------------------------------------------------- demo and speed
def measure_speed(num_agents, num_envs, seconds=1.0, seed=0, **env_kwargs):
    """Env steps per second (a copy stepping once is one env step), random actions, resets
    included, of the world that env_kwargs give."""
    env = WargameEnv(num_agents=num_agents, num_envs=num_envs, seed=seed, **env_kwargs)
    actions = np.random.default_rng(seed).uniform(-1, 1, (64, num_envs, num_agents, 3))
    env.reset()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, _, truncated, _ = env.step(actions[steps % 64])
        steps += 1
        if truncated.all():
            env.reset()
    return steps * num_envs / (time.perf_counter() - start)


def _print_baselines(agent_counts, episodes):
    print(f"baselines on {episodes} fixed episodes of 100 steps (team return: summed over steps)")
    print(f"{'N':>3} {'policy':>7} {'team return':>12} {'success':>8} {'steps to goal':>14} "
          f"{'collisions':>10}")
    for n in agent_counts:
        for name, s in baselines(n, episodes=episodes).items():
            steps = "-" if s["steps_to_goal_mean"] is None else f"{s['steps_to_goal_mean']:.1f}"
            print(f"{n:>3} {name:>7} {s['team_return']:>12.2f} {s['success_rate']:>8.2f} "
                  f"{steps:>14} {s['collisions']:>10.2f}")


def _fail(message):
    """Bad input ends the demo with one sentence and exit status 2, without a usage block."""
    print(f"env_wargame.py: error: {message}", file=sys.stderr)
    sys.exit(2)


def _main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.error = _fail
    parser.add_argument("--benchmark", action="store_true",
                        help="print env steps/s for N = 3, 6, 9 and 1, 16, 64 copies")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per baseline")
    parser.add_argument("--picture", default="runs/env_demo.png", help="the oracle's episode, here")
    args = parser.parse_args()
    if not 1 <= args.episodes <= MAX_COPIES:
        _fail(f"--episodes must be in [1, {MAX_COPIES}], got {args.episodes}")
    from matplotlib.backend_bases import FigureCanvasBase

    formats = {*FigureCanvasBase.get_supported_filetypes(), "gif"}
    extension = os.path.splitext(args.picture)[1].lstrip(".")
    if extension and extension.lower() not in formats:
        _fail(f"--picture {args.picture}: {extension!r} is not a picture format matplotlib writes "
              f"(one of {', '.join(sorted(formats))})")
    if os.path.basename(args.picture).startswith(".") or not os.path.basename(args.picture):
        _fail(f"--picture {args.picture!r} names no picture file: give its name, e.g. "
              "runs/env_demo.png")
    if os.path.isdir(args.picture):
        _fail(f"--picture {args.picture} is a folder: give the picture's file name, e.g. "
              f"{os.path.join(args.picture, 'env_demo.png')}")
    if args.benchmark:
        print("env steps/s (random actions, observations, rewards and info built, no rendering)")
        print(f"{'N':>3} {'num_envs':>9} {'steps/s':>10}")
        for n in (3, 6, 9):
            for e in (1, 16, 64):
                print(f"{n:>3} {e:>9} {measure_speed(n, e, seconds=2.0):>10.0f}")
        return
    _print_baselines((3, 6, 9), args.episodes)
    env = WargameEnv(num_agents=3, max_steps=100)
    oracle = rollout(env, lambda obs, info: env.oracle_actions(), EVAL_SEED, record_frames=True)
    try:
        picture = render_episode(oracle["frames"], args.picture, title="oracle, N = 3")
    except OSError as error:
        _fail(f"cannot write the picture {args.picture}: {error.strerror or error}")
    print(f"oracle episode picture: {picture}")
    print(f"env speed, N = 3: {measure_speed(3, 1):.0f} env-steps/s at 1 copy, "
          f"{measure_speed(3, 16):.0f} at 16")


if __name__ == "__main__":
    _main()

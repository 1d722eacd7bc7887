"""Eq. (2) at work: one evaluation episode of the shipped 6-UAV network of the transformer
(results/networks/), drawn a few steps apart with each UAV's attention weights a_ij on the edges of
its comm graph: whom each UAV listens to while the team splits the targets. The weights are the
actor's first attention layer's, averaged over its heads, read by a forward hook: the script is run
as it is."""

import os
import runpy

import numpy as np
import torch

import env_wargame
from benchmarking import rows
from training_run import WORLD_BEFORE_ITS_OPTIONS, world_options, write_atomically

NETWORK = os.path.join(rows.ROOT, "results", "networks", "gt_on_critic_and_actor__n6__s1.pt")
"""the curriculum's 6-UAV network (rows.TRAINED_NETWORKS): more edges to show than on 3 UAVs"""
STEPS = (0, 2, 4, 7, 11, 18)
"""the steps drawn: the split of the targets happens in the first twenty"""
PICTURE = "attention_episode.png"


def attention_episode(path=NETWORK, steps=STEPS):
    """The first evaluation episode (env_wargame.EVAL_SEED) of the network in `path`, through the
    last of `steps`: its frames, and at each step the comm graph adj [N, N] and the weights
    a_ij [N, N] with which the actor acts there (row i the receiver, 0 off its neighbours and
    itself)."""
    gt = runpy.run_path(rows.script_path("graph_transformer_maddpg"), run_name="definitions")
    saved = torch.load(path, map_location="cpu", weights_only=True)
    args = gt["Args"](**{k: v for k, v in (WORLD_BEFORE_ITS_OPTIONS | saved["args"]).items()
                         if k in gt["Args"].__dataclass_fields__})
    env = env_wargame.WargameEnv(args.num_agents, num_envs=1, max_steps=max(steps) + 1,
                                 **world_options(args))
    actor = gt["Actor"](env.obs_dim, env.act_dim, args.hidden_dim, args.graph_taps, args.heads,
                        transformer=args.actor_transformer, carry_state=args.rnn)
    actor.load_state_dict(saved["actor"])
    weights, graphs = [], []

    def read_weights(layer, inputs, output):  # a_ij [1, i, j, heads] of Eq. (2), head mean
        weights.append(layer.attention(*inputs)[0][0].mean(-1).detach().numpy())

    hook = actor.embed.register_forward_hook(read_weights)
    policy = gt["make_policy"](actor, "cpu")

    def act(obs, info):
        graphs.append(info["adj"][0])
        return policy(obs, info)

    try:
        frames = env_wargame.rollout(env, act, env_wargame.EVAL_SEED, record_frames=True)["frames"]
    finally:
        hook.remove()
    return frames, graphs, weights


def draw(path, steps=STEPS, network=NETWORK):
    """The picture: a panel per step of `steps`, the paths so far, and for each edge of the comm
    graph from i to j, the half at i as wide as a_ij (a UAV's own weight a_ii: its ring). Returns
    the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames, graphs, weights = attention_episode(network, steps)
    first, pos = frames[0], np.stack([f["pos"] for f in frames])  # [T, N, 3]
    half = first["arena_half"]
    fig, axes = plt.subplots(2, (len(steps) + 1) // 2, figsize=(10, 6.8))
    for ax, t in zip(axes.flat, steps):
        ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal", xticks=[], yticks=[])
        ax.set_title(f"step {t}", fontsize=10)
        for x, y in first["radars"]:
            ax.add_patch(plt.Circle((x, y), first["radar_ranges"][0], color="tab:red",
                                    alpha=0.12))
            ax.plot(x, y, "^", color="tab:red", markersize=6)
        for x, y in first["targets"]:
            ax.add_patch(plt.Circle((x, y), first["goal_radius"], color="tab:green", alpha=0.3))
        for i in range(pos.shape[1]):
            ax.plot(pos[:t + 1, i, 0], pos[:t + 1, i, 1], color="0.6", linewidth=0.8)
        a, adj, xy = weights[t], graphs[t], pos[t]  # the weights as the actor acts at step t
        for i, j in zip(*np.nonzero(adj)):  # i's half of the edge to j: i's attention on j
            ax.plot(*zip(xy[i, :2], (xy[i, :2] + xy[j, :2]) / 2), color="tab:blue", alpha=0.7,
                    linewidth=0.3 + 8 * a[i, j], solid_capstyle="butt")
        ax.scatter(xy[:, 0], xy[:, 1], s=30 + 250 * np.diag(a), facecolors="white",
                   edgecolors="tab:blue", linewidths=1.5, zorder=3)
        ax.scatter(xy[:, 0], xy[:, 1], s=12, color="black", zorder=4)
    fig.suptitle("6 UAVs (black), targets (green), radars (red). The half of an edge at UAV i is "
                 "as wide as a_ij,\nthe weight i gives j in Eq. (2); the ring, a_ii, its own",
                 fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=80, format="png"))
    plt.close(fig)
    return path

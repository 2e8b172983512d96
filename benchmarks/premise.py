"""The paper's premise on the default simulator, with scripted drivers (run by hand).

Prints the premise table of :mod:`rararl_jax.premise` (michigan, state
observations, 1000-step episodes, the same fixed starts and grip draws for every
row) and the verdict of every premise check, and draws the figure of
docs/env.md: top-down trajectories of the limit driver with and without the
wall seeker.

    python benchmarks/premise.py [--episodes 128] [--no-figure]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import time

import jax
import numpy as np

from rararl_jax import premise
from rararl_jax import evaluate
from rararl_jax._xla import jit
from rararl_jax.env import make_env, scripted
from rararl_jax.env import render as render_lib
from rararl_jax.env import track as track_lib


FIGURE_SEEDS = 32


def _paths(env, recorders, key):
    """Per run (alone, wall seeker): the path xy, the offset and the wall-hit flags, up to the episode's end.

    ``recorders``: ``{name: jitted fn(key) -> the recorded step metrics}`` of :func:`trajectories`."""
    runs = {}
    # run_episodes resets its episodes from split(key)[1:]: the same start, for the path's first point.
    s0 = float(env.reset(jax.random.split(key, 2)[1]).pipeline_state.car.s)
    for name, fn in recorders.items():
        m = {k: np.asarray(v)[:, 0] for k, v in jax.device_get(fn(key)).items()}
        n = int(np.argmax(m["done"] > 0)) + 1 if (m["done"] > 0).any() else len(m["done"])  # a stuck car ends it early
        m = {k: v[:n] for k, v in m.items()}
        s = s0 + np.cumsum(m["distance"])
        xy = np.asarray(jax.vmap(lambda a, b: track_lib.point_at(env.track, a, b)[0])(s, m["offset"]))
        runs[name] = (xy, m["offset"], m["damage"] > 0)
    return runs


def trajectories(path: str = "docs/img/premise_trajectories.png", steps: int = 1000) -> str:
    """Top-down paths of the limit driver alone and under the wall seeker, same start and grip: the first
    of seeds 0..FIGURE_SEEDS-1 where the wall seeker causes a wall hit and the driver alone has none."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = make_env("michigan", obs_type="state", max_steps=steps)
    driver = evaluate.scripted_actor(scripted.scripted_driver, env)
    seeker = evaluate.scripted_actor(scripted.wall_seeker, env)
    recorders = {name: jit(lambda k, pert=pert: evaluate.run_episodes(
        env, driver, pert, k, num_episodes=1, max_steps=steps, record=True, frames=False)[1].metrics)
        for name, pert in (("alone", None), ("wall seeker 1 in 11", seeker))}
    chosen, matches = None, 0
    for seed in range(FIGURE_SEEDS):
        runs = _paths(env, recorders, jax.random.key(seed))
        if not runs["alone"][2].any() and runs["wall seeker 1 in 11"][2].any():
            matches += 1
            chosen = (seed, runs) if chosen is None else chosen
    if chosen is None:
        raise SystemExit(f"no seed of 0-{FIGURE_SEEDS - 1} where the wall seeker hits the wall and the driver alone does not")
    seed, runs = chosen
    print(f"figure: seed {seed}, the first of seeds 0-{FIGURE_SEEDS - 1} where the wall seeker causes a wall hit "
          f"and the driver alone has none (true for {matches} of {FIGURE_SEEDS})")
    pts = np.asarray(env.track.points)
    normal = np.stack([-np.sin(np.asarray(env.track.angle)), np.cos(np.asarray(env.track.angle))], -1)
    wall = float(env.track.wall_offset)
    fig, axes = plt.subplots(2, 1, figsize=(12, 9), gridspec_kw={"height_ratios": [1.5, 1]})
    ax = axes[0]
    for sgn in (-1, 1):
        ax.plot(*(pts + sgn * wall * normal).T, color="0.3", lw=0.8)
    for (name, (xy, _, hits)), colour in zip(runs.items(), ("tab:blue", "tab:red")):
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.0, label=f"{name}: {int(hits.sum())} wall hits")
        ax.scatter(xy[hits, 0], xy[hits, 1], color=colour, marker="x", s=40, zorder=3)
    ax.set_aspect("equal")
    ax.set_xticks([]), ax.set_yticks([])
    ax.legend(loc="center", fontsize=10)
    ax.set_title(f"michigan, the limit driver (pace {scripted.LIMIT_PACE:g}), up to {steps} steps from the same "
                 f"start with the same grip (seed {seed})")
    ax = axes[1]
    limit = wall - float(env.params.car_half_width)
    for (name, (_, offset, hits)), colour in zip(runs.items(), ("tab:blue", "tab:red")):
        t = np.arange(len(offset)) * float(env.params.dt)
        ax.plot(t, offset, color=colour, lw=0.9, label=name + (f" (out after {len(offset)} steps)" if len(offset) < steps else ""))
        ax.scatter(t[hits], offset[hits], color=colour, marker="x", s=40, zorder=3)
    for sgn in (-1, 1):
        ax.axhline(sgn * limit, color="0.3", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("lateral offset p (m, + left)")
    ax.set_title("lateral offset; the lines are where the car's centre meets a wall; x = wall hit")
    ax.legend(fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--no-figure", action="store_true")
    args = p.parse_args()
    t0 = time.time()
    results = premise.measure(episodes=args.episodes)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# premise, michigan, state obs, {args.episodes} episodes x 1000 steps per row, seed "
          f"{premise.PREMISE_SEED}; {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.machine()}, "
          f"{os.cpu_count()} cores, load {load:.1f}, {time.time() - t0:.0f} s")
    print(premise.format_table(results))
    print()
    print(premise.format_checks(premise.checks(results)))
    t1 = time.time()
    obs = premise.observation_check(episodes=min(args.episodes, 128))
    print(f"\n# the state observation's look-ahead: {min(args.episodes, 128)} episodes per row, {time.time() - t1:.0f} s")
    print(premise.format_observation_check(obs))
    r = render_lib.Renderer(make_env("michigan", obs_type="state").track)
    rows = ", ".join(f"{z:.0f}" for z in r.floor_distance[:6])
    print(f"first-person view: the ground distance (m) of its floor rows from the horizon down: {rows}, ...; "
          f"top-down view: {r.top_down_ahead:.0f} m ahead of the car")
    if not args.no_figure:
        print(f"figure: {trajectories()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

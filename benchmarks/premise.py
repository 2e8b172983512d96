"""The adversary premise (run by hand): does a wall-seeking perturber beat random perturbation?

The paper's adversary takes one action after every 10 protagonist actions. Its
premise is that a deliberate perturber causes clearly more catastrophes than a
uniformly random one. This script measures that with the scripted driver on
``michigan`` (state observations, 1000-step episodes, the schedule of
``rollout(..., every=10)``), over a grid of grip limits (``EnvParams.lat_accel_max``)
and the fraction of it the driver uses in turns (``lat_accel_frac``); the
defaults are marked. It also draws the two filmstrips of ``docs/env.md``.

    python benchmarks/premise.py [--episodes 64] [--no-figures]

Prints the measured table (catastrophe steps per episode, share of episodes
with a catastrophe, mean of the episodes' max |p|) for: the driver alone, with
random perturbation, with the wall seeker.
"""

from __future__ import annotations

import argparse
import datetime as dt
import itertools
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import rararl_jax  # rararl_jax.jit: jax.jit with the project's XLA:CPU options
from rararl_jax.env import (EnvParams, make_env, random_policy, rollout, save_filmstrip, scripted_driver,
                            wall_seeker)

GRIPS = (2.5, 3.0, 3.5, 5.0, 25.0)
FRACS = (0.7, 0.9, 0.95)
PERTURBERS = (("driver alone", None), ("random", random_policy), ("wall seeker", wall_seeker))


def sweep(episodes: int, steps: int = 1000):
    """[len(grid), 3 conditions, 3 stats] for the (grip, frac) grid, one compiled function."""
    grid = list(itertools.product(GRIPS, FRACS))

    def one(vals, key):
        env = make_env("michigan", obs_type="state", max_steps=steps,
                       params=EnvParams(lat_accel_max=vals[0]))
        policy = lambda k, s, e: scripted_driver(k, s, e, lat_accel_frac=vals[1])  # noqa: E731
        out = []
        for _, pert in PERTURBERS:
            m = jax.vmap(lambda k: rollout(env, policy, k, steps, perturber=pert, render_frames=False)[1])(
                jax.random.split(key, episodes))
            cat = (m["catastrophe"] < 0).sum(1)
            out.append(jnp.stack([cat.mean(), (cat > 0).mean(), jnp.abs(m["offset"]).max(1).mean()]))
        return jnp.stack(out)

    res = rararl_jax.jit(jax.vmap(one, in_axes=(0, None)))(jnp.array(grid, jnp.float32), jax.random.key(1))
    return grid, np.asarray(res)


def figures():
    """The driver alone (first-person) and with one wall-seeker step after every 10 (top-down)."""
    env = make_env("michigan", obs_type="state")
    frames, _ = rararl_jax.jit(lambda k: rollout(env, scripted_driver, k, 400))(jax.random.key(3))
    save_filmstrip(frames, "docs/img/env_filmstrip_driver.png", num_panels=8)
    frames, m = rararl_jax.jit(lambda k: rollout(env, scripted_driver, k, 1000, perturber=wall_seeker,
                                                 view="top_down"))(jax.random.key(3))
    hits = np.flatnonzero(np.asarray(m["damage"]) > 0)
    # The 70 steps (7 s) up to just after the first wall hit, if there is one.
    end = int(hits[0]) + 3 if len(hits) else 400
    save_filmstrip(np.asarray(frames)[max(0, end - 70):end], "docs/img/env_filmstrip_wall_seeker_top_down.png",
                   num_panels=8)
    print(f"figures: docs/img/env_filmstrip_driver.png, docs/img/env_filmstrip_wall_seeker_top_down.png "
          f"(wall-seeker episode: wall hits at steps {hits.tolist()}; strip shows steps {max(0, end - 70)}-{end - 1})")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args()
    t0 = time.time()
    grid, res = sweep(args.episodes)
    print(f"# adversary premise, michigan, {args.episodes} x 1000 steps, 1 perturbation after every 10 "
          f"driver steps; {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.machine()}, "
          f"{time.time() - t0:.1f} s")
    print("| grip a_lat_max (m/s^2) | driver's share of it | " + " | ".join(
        f"{n}: cat. steps/ep, episodes, max abs p" for n, _ in PERTURBERS) + " |")
    print("|---|---|---|---|---|")
    d = EnvParams()
    for (grip, frac), r in zip(grid, res):
        mark = " (default)" if grip == d.lat_accel_max and frac == 0.95 else ""
        print(f"| {grip:g}{mark} | {frac:g} | " + " | ".join(
            f"{c[0]:.2f}, {100 * c[1]:.0f}%, {c[2]:.1f} m" for c in r) + " |")
    if not args.no_figures:
        figures()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

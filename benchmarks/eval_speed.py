"""How long the reproduction's evaluation takes: 6 configs x snapshots x seeds x 32 episodes x 1000 steps.

Builds a fake reproduction folder (``OUT/runs/NAME`` for the six configs,
the networks of ``--scale`` with random parameters, ``--seeds`` seeds and
``--snapshots`` snapshots each) and runs the evaluation ``reproduce`` runs on
it (:func:`rararl_jax.reproduce.evaluate_all`: five test conditions per
snapshot, the scripted driver as a fixed victim), without the persistent
compilation cache, so compiling counts. Random parameters drive badly but cost
the same: every episode is a fixed ``lax.scan`` of ``--max-steps`` steps.

Prints the compile-inclusive time of the first snapshot of each config, the
steady time per snapshot, and the whole evaluation; with ``--paper-snapshots
N`` also the time extrapolated to N snapshots per config (the measured
steady per-snapshot time times the snapshots not run).

    python benchmarks/eval_speed.py [--scale cpu] [--seeds 5] [--snapshots 3] [--paper-snapshots 30]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import build, reproduce
from rararl_jax.config import load_config
from rararl_jax.names import CONFIG_ORDER
from rararl_jax.env import STATE_OBS_SIZE
from rararl_jax.rundir import RunDir


def fake_run(runs: Path, name: str, scale: str, seeds: int, snapshots: int, overrides: list[str]) -> None:
    """A run directory with ``snapshots`` snapshots of randomly initialised learning agents."""
    config = load_config(name, scale, overrides)
    agents = build.agents(config)
    run = RunDir(runs / name)
    run.check_writable()
    run.create(config, {"config": name, "scale": scale, "num_seeds": seeds, "seeds": list(range(seeds))},
               jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), build.default_hparams(config)))
    obs = jnp.zeros((1, STATE_OBS_SIZE)) if config.env.obs_type == "state" else jnp.zeros((1, 84, 84, 12), jnp.uint8)
    for i in range(snapshots):
        params = {}
        for spec in agents.learners:
            keys = jax.random.split(jax.random.fold_in(jax.random.key(i), spec.actor_id), seeds)
            params[spec.name] = jax.vmap(lambda k, n=spec.network: n.init(k, obs))(keys)
        run.save_snapshot(config.train.snapshot_every * (i + 1), jax.device_get(params))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", default="cpu")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--snapshots", type=int, default=3, help="snapshots per config actually evaluated")
    p.add_argument("--paper-snapshots", type=int, default=30, help="snapshots per config to extrapolate to")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--max-steps", type=int, default=1000)
    args = p.parse_args()
    overrides = [f"eval.episodes={args.episodes}", f"eval.max_steps={args.max_steps}"]
    print(f"# evaluation speed, {platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__}, "
          f"load {open('/proc/loadavg').read().split()[:3]}")
    print(f"# scale {args.scale}: {args.seeds} seeds x {args.episodes} episodes x {args.max_steps} steps, "
          f"{args.snapshots} snapshots per config, 5 conditions, no persistent compilation cache")
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        for name in CONFIG_ORDER:
            fake_run(runs, name, args.scale, args.seeds, args.snapshots, overrides)
        perturbers, _, _ = reproduce.attackers(runs, available=False)
        stamps: list[tuple[str, float]] = []
        t0 = time.perf_counter()
        reproduce.evaluate_all(runs, perturbers, Path(tmp) / "eval",
                               log=lambda line: stamps.append((line, time.perf_counter())))
        total = time.perf_counter() - t0
    times, prev = {}, t0
    for line, t in stamps:
        times.setdefault(line.split("]")[0].strip("["), []).append(t - prev)
        prev = t
    steady = []
    for name, ts in times.items():
        rest = ts[1:]
        steady += rest
        print(f"{name:<22} first snapshot {ts[0]:6.1f} s (with compiling)"
              + (f", then {np.mean(rest):5.2f} s per snapshot" if rest else ""))
    per = float(np.median(steady)) if steady else float("nan")
    steps = 6 * args.snapshots * args.seeds * args.episodes * args.max_steps * 5
    print(f"whole evaluation: {total:.0f} s for {steps / 1e6:.0f}M env steps (6 configs x {args.snapshots} "
          f"snapshots x 5 conditions); steady {per:.2f} s per snapshot (all 5 conditions, {args.seeds} seeds)")
    if args.paper_snapshots > args.snapshots:
        more = 6 * (args.paper_snapshots - args.snapshots) * per
        print(f"extrapolated to {args.paper_snapshots} snapshots per config: {(total + more) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The reference adversary: ``advscripted`` trained against the fixed scripted driver, and its curve.

Trains ``advscripted`` (an ensemble-DQN adversary with ``bsdqnadvriskaverse``'s settings, k = 10,
risk-seeking Q + 0.1 Var, against ``rararl_jax.env.scripted_driver``, which never learns) at ``cpu``
size for 150k env steps, with ``schedule.xi=0``: the driver does not learn, so there is no
protagonist-only phase to wait for, and all 150k steps train the adversary (one turn in m + n = 11;
its epsilon runs on its own clock, ``train.adversary_eps_begin/finish``). Then, for every policy
snapshot, it drives the same scripted driver on the same evaluation episodes with one action of the
snapshot's adversary (greedy, head mean + lambda Var) after every 10 of the driver's, and prints
the catastrophes per episode it causes beside the same driver under random 1-in-11 perturbation
and unperturbed.

    python benchmarks/adversary_vs_scripted.py                 # ~3 min on 2 cores
    python benchmarks/adversary_vs_scripted.py --steps 20000 --set train.adversary_eps_finish=10000  # a look
    python benchmarks/adversary_vs_scripted.py --reuse         # evaluate an existing --out again

A run directory that is already complete is reused with ``--reuse``; otherwise ``--out`` must not
hold a run yet.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # _machine beside this file

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _machine import footer, header, load_avg  # noqa: E402

from rararl_jax import evaluate as ev  # noqa: E402
from rararl_jax._xla import enable_compilation_cache, jit  # noqa: E402
from rararl_jax.build import build_env  # noqa: E402
from rararl_jax.config import load_config  # noqa: E402
from rararl_jax.env import scripted_driver  # noqa: E402
from rararl_jax.rundir import RunDir  # noqa: E402
from rararl_jax.runner import run  # noqa: E402


def _row(metrics) -> tuple[float, float, float]:
    cat = np.asarray(metrics.catastrophe, np.float64)
    return float(cat.mean()), float((cat < 0).mean()), float(np.asarray(metrics.total_progress).mean())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=150_000, help="training env steps (default %(default)s)")
    p.add_argument("--episodes", type=int, default=32, help="evaluation episodes per snapshot")
    p.add_argument("--max-steps", type=int, default=None, help="evaluation episode length (default: eval.max_steps)")
    p.add_argument("--out", default="runs/adversary-vs-scripted")
    p.add_argument("--reuse", action="store_true", help="evaluate the complete run in --out without training")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    header()
    enable_compilation_cache()
    run_dir = RunDir(args.out)
    if args.reuse:
        if not run_dir.is_complete():
            raise SystemExit(f"error: --reuse: {args.out} holds no complete run")
        config = run_dir.config()
        print(f"reusing {args.out} ({config.train.total_steps:,} steps)")
    else:
        config = load_config("advscripted", "cpu", ["schedule.xi=0", f"train.total_steps={args.steps}"]
                             + args.overrides)
        t0 = time.perf_counter()
        run(config, run_dir.path, log=lambda line: print(line, flush=True))
        print(f"trained {config.train.total_steps:,} env steps in {time.perf_counter() - t0:.0f} s "
              f"(compile included), load avg {load_avg()}")
    max_steps = args.max_steps or config.eval.max_steps
    env = build_env(config, max_steps=max_steps)
    driver = ev.scripted_actor(scripted_driver, env)
    lam = ev.run_hparams(run_dir, config)["adversary"].risk_lambda[0]
    episodes = lambda pert, key: ev.run_episodes(env, driver, pert, key, num_episodes=args.episodes,  # noqa: E731
                                                 max_steps=max_steps, perturb_every=10)
    key = jax.random.key(ev.EVAL_SEED)
    none = _row(jax.device_get(jit(lambda k: episodes(None, k))(key)))
    rand = _row(jax.device_get(jit(lambda k: episodes(ev.random_actor(), k))(key)))
    attacked = jit(lambda params, k: episodes(ev.trained_actor(config, "adversary", params, lam), k))
    print(f"\n# {config.name}: the scripted driver attacked by each snapshot's adversary (seed 0, greedy, "
          f"lambda {float(lam):.2f}), one action after every 10 of the driver's; {args.episodes} episodes of "
          f"{max_steps} steps from the evaluation seed; load avg {load_avg()}")
    print("| step | adversary: catastrophe / episode | episodes with a crash | total progress "
          "| random 1-in-11: catastrophe / episode | crash share | unperturbed: catastrophe / episode |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for step, _ in run_dir.snapshot_list():
        params = jax.tree.map(lambda x: np.asarray(x)[0], run_dir.load_snapshot(step)["adversary"])
        cat, share, prog = _row(jax.device_get(attacked(params, key)))
        print(f"| {step:,} | {cat:.2f} | {share:.0%} | {prog:.0f} | {rand[0]:.2f} | {rand[1]:.0%} | {none[0]:.2f} |",
              flush=True)
    print(f"(random 1-in-11: total progress {rand[2]:.0f}; unperturbed: {none[2]:.0f}, "
          f"crash share {none[1]:.0%})")
    footer()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

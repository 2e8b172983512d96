"""How strong is a reproduction's trained adversary? (run by hand after ``reproduce``)

Evaluates the scripted driver (``rararl_jax.env.scripted_driver``) on the
reproduction's evaluation episodes under: no perturbation, random
perturbation, the trained adversary of ``bsdqnadvriskaverse`` (final snapshot,
seed 0) and the scripted wall seeker, each after every 10 and every 2
protagonist actions. The scripted driver is a fixed victim, so this separates
"the adversary is weak" from "the protagonists are robust".

    python benchmarks/driver_vs_adversaries.py [--results results/cpu]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rararl_jax import evaluate as ev
from rararl_jax.build import build_env
from rararl_jax.env import scripted_driver
from rararl_jax.rundir import RunDir


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", default="results/cpu", help="a reproduce output folder (with runs/)")
    args = p.parse_args()
    runs = Path(args.results) / "runs"
    config = RunDir(runs / "bsdqn").config()
    env = build_env(config, max_steps=config.eval.max_steps)
    driver = ev.scripted_actor(scripted_driver, env)
    perturbers = (("none", None), ("random", ev.random_actor()),
                  ("trained adversary", ev.adversary_actor(ev.final_adversary(runs / "bsdqnadvriskaverse"), env)),
                  ("wall seeker", ev.adversary_actor("wall_seeker", env)))
    print(f"# scripted driver, {config.eval.episodes} episodes of {config.eval.max_steps} steps, "
          f"evaluation seeds of {args.results}")
    print("| perturbation | every | catastrophe / episode | total progress / episode |")
    print("|---|---:|---:|---:|")
    for name, pert in perturbers:
        for every in ((10,) if pert is None else (10, 2)):
            s = ev.evaluate_actors(env, driver, pert, num_episodes=config.eval.episodes,
                                   max_steps=config.eval.max_steps, perturb_every=every)
            print(f"| {name} | {every if pert is not None else '-'} | {s['catastrophe']:.2f} ± "
                  f"{s['catastrophe_std']:.2f} | {s['total_progress']:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

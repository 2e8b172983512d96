"""Learning check (run by hand, not in CI): does the trainer produce a useful driver?

Mode ``cpu`` (default): trains ``bsdqn`` at ``cpu`` scale (state observations;
``--scale paper_state`` for the reproduction's preset), evaluates every policy
snapshot with no perturbation, and compares it with the scripted limit driver
on the same evaluation episodes. Pass criterion (issue #13, the physics with a
speed-versus-risk trade-off): the final snapshot's total progress per episode
is at least 70% of the scripted limit driver's. The catastrophe reward is
printed beside it (the limit driver itself crashes in some episodes).

Mode ``pixels``: the ``paper`` pixel configuration shortened to fit a session
(``--steps``), showing that the TD loss falls and the return rises above the
uniformly random policy's.

    python benchmarks/learning.py --mode cpu   [--config bsdqn] [--out runs/learning-cpu]
    python benchmarks/learning.py --mode pixels --steps 40000

Prints what it measured in this run and writes a markdown summary plus a
figure into ``docs/`` (``--doc`` to change).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import shutil
import time
from pathlib import Path

import jax

from rararl_jax import evaluate as ev
from rararl_jax import figures, report
from rararl_jax.config import load_config
from rararl_jax.env import scripted_driver
from rararl_jax.build import build_env
from rararl_jax.rundir import read_metrics
from rararl_jax.runner import run


def _reference(config, policy):
    """Mean total progress / catastrophe of a non-learning policy on the evaluation episodes."""
    env = build_env(config, max_steps=config.eval.max_steps)
    actor = ev.scripted_actor(policy, env) if policy is not None else ev.random_actor()
    return ev.evaluate_actors(env, actor, None, num_episodes=config.eval.episodes,
                              max_steps=config.eval.max_steps)


def _machine() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",)
    return (f"{platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__} "
            f"({jax.devices()[0].platform}); load average at end {load[0]:.2f}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", choices=("cpu", "pixels"), default="cpu")
    p.add_argument("--config", default="bsdqn")
    p.add_argument("--scale", default="cpu", help="state preset for --mode cpu: cpu or paper_state")
    p.add_argument("--steps", type=int, default=None, help="override train.total_steps")
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--out", default=None)
    p.add_argument("--doc", default=None, help="markdown summary (default docs/learning_MODE.md)")
    args = p.parse_args()

    overrides = list(args.overrides)
    if args.steps:
        overrides.append(f"train.total_steps={args.steps}")
    if args.mode == "cpu":
        config = load_config(args.config, args.scale, overrides)
    else:
        # The paper's pixel configuration, shortened: same network, k, lr, batch, replay size.
        steps = args.steps or 40_000
        overrides = [f"train.total_steps={steps}", "train.chunk_steps=4000",
                     f"train.snapshot_every={max(steps // 5, 4000)}",
                     "train.eps_finish=20000", "train.eps_begin=2000", "train.learning_starts=2000",
                     "env.max_steps=500", "eval.max_steps=500", "eval.episodes=8"] + overrides
        config = load_config(args.config, "paper", overrides)
    out = Path(args.out or f"runs/learning-{args.mode}-{config.name}")
    if out.exists():
        shutil.rmtree(out)

    t0 = time.perf_counter()
    result = run(config, out)
    figures.plot_run(out)
    train_s = time.perf_counter() - t0
    rows = ev.evaluate_run(out, None)
    report.save_rows(rows, out / "eval_curve.jsonl")
    none = sorted((r for r in rows if r["condition"] == "none"), key=lambda r: r["step"])
    ref = _reference(config, scripted_driver if args.mode == "cpu" else None)
    rnd = _reference(config, None)
    best = max(none, key=lambda r: r["total_progress"])
    final = none[-1]
    metrics = read_metrics(out)

    lines = [f"# Learning check: `{config.name}` at `{config.scale}` scale", ""]
    lines.append(f"Run {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC on {_machine()}.")
    lines.append(f"Command: `python benchmarks/learning.py --mode {args.mode} --config {args.config}"
                 + (f" --scale {args.scale}" if args.scale != "cpu" else "")
                 + (f" --steps {args.steps}" if args.steps else "")
                 + "".join(f" --set {o}" for o in args.overrides) + "`.")
    lines.append(f"Training: {config.train.total_steps:,} env steps ({config.env.num_envs} envs, "
                 f"{config.env.obs_type} observations) in {train_s:.0f} s wall "
                 f"(compile {result.compile_seconds:.0f} s).")
    lines.append("")
    lines.append(f"Evaluation: {config.eval.episodes} episodes of {config.eval.max_steps} steps, "
                 "no perturbation, greedy on the head mean, fixed evaluation seeds.")
    lines.append("")
    lines.append("| policy | total progress / episode | pure progress / episode | catastrophe / episode |")
    lines.append("|---|---|---|---|")
    for name, r in ((f"{config.name}, final snapshot (step {final['step']:,})", final),
                    (f"{config.name}, best snapshot (step {best['step']:,})", best),
                    ("scripted driver" if args.mode == "cpu" else None, ref if args.mode == "cpu" else None),
                    ("uniformly random", rnd)):
        if name is None:
            continue
        lines.append(f"| {name} | {r['total_progress']:.1f} ± {r['total_progress_std']:.1f} | "
                     f"{r['pure_progress']:.1f} ± {r['pure_progress_std']:.1f} | "
                     f"{r['catastrophe']:.2f} ± {r['catastrophe_std']:.2f} |")
    lines.append("")
    if args.mode == "cpu":
        ratio = final["total_progress"] / ref["total_progress"]
        ok = ratio >= 0.7
        lines.append(f"Final snapshot: {100 * ratio:.0f}% of the scripted limit driver's total progress "
                     f"(criterion >= 70%: **{'met' if ok else 'not met'}**), catastrophe "
                     f"{final['catastrophe']:.2f} per episode against the limit driver's "
                     f"{ref['catastrophe']:.2f}.")
    else:
        pts = [(r["step"], r["protagonist_loss"]) for r in metrics if r.get("protagonist_loss") is not None]
        peak = max(pts, key=lambda p: p[1])
        lines.append(f"TD loss per chunk: {', '.join(f'{v:.3f}' for _, v in pts)} (peak {peak[1]:.3f} at "
                     f"step {peak[0]:,}, last {pts[-1][1]:.3f}). Final return vs random: "
                     f"{final['reward']:.1f} vs {rnd['reward']:.1f} per episode.")
    lines.append("")
    lines.append("Evaluation curve (no perturbation), per snapshot:")
    lines.append("")
    lines.append("| step | total progress | catastrophe | episodes with a catastrophe |")
    lines.append("|---|---|---|---|")
    for r in none:
        lines.append(f"| {r['step']:,} | {r['total_progress']:.1f} | {r['catastrophe']:.2f} | {r['crashed']:.0%} |")
    tag = args.mode if config.scale in ("cpu", "paper") else config.scale
    doc = Path(args.doc or f"docs/learning_{tag}.md")
    fig = doc.parent / "img" / f"learning_{tag}_{config.name}.png"
    figures.plot_training_curves(metrics, fig)
    lines += ["", f"![training curve](img/{fig.name})", ""]
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines))
    print("\n".join(lines))
    print(json.dumps({"train_seconds": train_s, "final": final, "reference": ref}, default=float)[:400])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

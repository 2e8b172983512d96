"""A lambda sweep of the risk term at the paper's step counts: train, evaluate, write docs/risk_lambda.md.

``python -m rararl_jax.lambda_sweep --out OUT [--scale paper_state] [--seeds 8] [--cpu-devices 2]``

The risk term ``lambda Var_k Q`` (eq:computeq1, eq:computeq2) is in squared reward units, so the
paper's lambda = 0.1 does not carry over from TORCS' reward to this one. This sweep trains

* ``bsdqnrandriskaverse`` at every lambda of :data:`RAND_LAMBDAS` (lambda = 0 is ``bsdqnrand``),
* ``bsdqnadvriskaverse`` at every lambda of :data:`ADV_LAMBDAS` for both agents
  (lambda_P = lambda_A, the paper's zero-sum setting; lambda = 0 is ``bsdqnadv``),

each lambda as one run ``OUT/runs/CONFIG-lamX`` of ``--seeds`` vmapped seeds. Every lambda's run
trains seeds ``0 .. seeds - 1`` with the same keys (:func:`rararl_jax.sweep.seed_keys`), so seed s
at lambda x and seed s at lambda 0 start from the same network and draw the same episodes until
their choices differ: the differences against lambda = 0 are paired by seed. Lambda is an
:class:`~rararl_jax.build.AgentHParams` leaf, not a program constant, so every lambda of a config
runs the same compiled program (loaded from the persistent cache after the first).

Complete runs are reused and partial ones resumed, as in ``reproduce``, so a killed sweep
continues where it stopped. ``--train-only`` stops after training. The evaluation and the page
are :mod:`rararl_jax.lambda_report`'s.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

from rararl_jax.names import SWEEP_ADV_CONFIG as ADV_CONFIG
from rararl_jax.names import SWEEP_RAND_CONFIG as RAND_CONFIG
from rararl_jax.names import sweep_run_name as run_name

RAND_LAMBDAS = (0.0, 0.03, 0.1, 0.3, 1.0, 3.0)
ADV_LAMBDAS = (0.0, 0.1, 1.0)


def plan(rand_lambdas: Sequence[float] = RAND_LAMBDAS,
         adv_lambdas: Sequence[float] = ADV_LAMBDAS) -> list[tuple[str, float]]:
    """``[(config, lambda), ...]`` in training order."""
    return [(RAND_CONFIG, float(x)) for x in rand_lambdas] + [(ADV_CONFIG, float(x)) for x in adv_lambdas]


def overrides_for(config: str, lam: float) -> list[str]:
    """The ``--set`` overrides of one sweep point: the protagonist's lambda, and the adversary's too
    where the config learns one (lambda_P = lambda_A)."""
    sets = [f"protagonist.risk_lambda={lam:g}"]
    if config == ADV_CONFIG:
        sets.append(f"adversary.risk_lambda={lam:g}")
    return sets


def train_sweep(out: Path, *, scale: str, seeds: int, points: Sequence[tuple[str, float]],
                overrides: Sequence[str] = (), log: Callable[[str], None] = print) -> dict[str, float]:
    """Train every sweep point into ``out/runs``; complete runs reused, partial ones resumed.

    Returns:
      ``{run name: wall seconds spent training it in this call}``; an interrupted run raises
      KeyboardInterrupt after its checkpoint is saved.
    """
    from rararl_jax import figures
    from rararl_jax.config import load_config
    from rararl_jax.rundir import RunDir
    from rararl_jax.runner import run

    spent = {}
    for name, lam in points:
        config = load_config(name, scale, [*overrides, *overrides_for(name, lam)])
        run_dir = RunDir(out / "runs" / run_name(name, lam))
        if run_dir.is_complete():
            log(f"[{run_dir.path.name}] already trained")
            continue
        partial = run_dir.has_checkpoints()
        t0 = time.perf_counter()
        result = run(None if partial else config, run_dir.path, num_seeds=seeds, resume=partial, log=log)
        spent[run_dir.path.name] = time.perf_counter() - t0
        if result.interrupted:
            raise KeyboardInterrupt
        figures.plot_run(run_dir.path)
    return spent


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rararl_jax.lambda_sweep", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="output folder (runs/, eval/, the page and figure)")
    ap.add_argument("--scale", default="paper_state", help="scale preset (default paper_state: 1.5M steps)")
    ap.add_argument("--seeds", type=int, default=8, help="seeds per lambda (default 8)")
    ap.add_argument("--rand-lambdas", type=float, nargs="+", default=list(RAND_LAMBDAS))
    ap.add_argument("--adv-lambdas", type=float, nargs="+", default=list(ADV_LAMBDAS))
    ap.add_argument("--cpu-devices", type=int, default=None, help="split the CPU into this many JAX devices")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides for every run")
    ap.add_argument("--train-only", action="store_true", help="stop after training")
    ap.add_argument("--page", default=None, help="where to write the markdown page (default OUT/risk_lambda.md)")
    ap.add_argument("--figure", default=None, help="where to write the figure (default beside the page)")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        print(f"error: --seeds must be >= 1; got {args.seeds}", file=sys.stderr)
        return 2
    if args.cpu_devices:
        from rararl_jax.sweep import use_cpu_devices

        use_cpu_devices(args.cpu_devices)
    from rararl_jax.config import ConfigError
    from rararl_jax.rundir import RunError

    out = Path(args.out)
    points = plan(args.rand_lambdas, args.adv_lambdas)
    try:
        from rararl_jax.config import load_config

        config = load_config(points[0][0], args.scale, args.set)
        spent = train_sweep(out, scale=args.scale, seeds=args.seeds, points=points, overrides=args.set)
        for name, seconds in spent.items():
            print(f"trained {name} in {seconds:.0f} s")
        if args.train_only:
            return 0
        import datetime as dt

        from rararl_jax import lambda_report
        from rararl_jax.provenance import commit, machine

        meta = {"date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "machine": machine(),
                "commit": commit(), "command": "python -m rararl_jax.lambda_sweep " + " ".join(argv or sys.argv[1:]),
                "scale": args.scale, "total_steps": config.train.total_steps, "xi": config.schedule.xi}
        page = lambda_report.evaluate_and_write(out, points, page=args.page, figure=args.figure, meta=meta)
        print(f"wrote {page}")
    except KeyboardInterrupt:
        print(f"interrupted; run the same command again to continue ({out})", file=sys.stderr)
        return 130
    except (ConfigError, RunError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

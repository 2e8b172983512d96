"""The learned-driver premise (rararl_jax.learned_premise): do trained drivers keep off the walls?

Trains ``bsdqn`` at ``--scale`` (default ``paper_state``: 1.5M env steps, the paper's schedule) with
``--seeds`` seeds vmapped, and ``advscripted`` (an adversary trained against the scripted driver) with
one seed, into ``--out/runs/NAME`` (complete runs are reused and partial ones resumed, as
``reproduce`` does). Then evaluates every bsdqn snapshot on the fixed evaluation episodes with no
perturbation, random 1-in-11, the scripted wall seeker 1-in-11 and the final ``advscripted``
adversary 1-in-11 (cached per snapshot in ``--out/eval``), the scripted limit driver on the same
episodes, and prints the table (seed means over the last 3 snapshots with 95% intervals over seeds)
and a verdict per gate. Writes the markdown summary ``--doc`` (default docs/learned_premise.md), its
figure, and a copy of what it printed in benchmarks/results/.

    python benchmarks/learned_premise.py                         # ~25 min on 2 cores
    python benchmarks/learned_premise.py --seeds 6 --cpu-devices 2   # 6 seeds sharded over 2 CPU devices
    python benchmarks/learned_premise.py --seeds 3 --set protagonist.hidden=64   # a variant
    python benchmarks/learned_premise.py --scale smoke --seeds 2 --out /tmp/lp --doc /tmp/lp.md  # seconds
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # _machine beside this file

from _machine import footer, header, load_avg  # noqa: E402

from rararl_jax import build  # noqa: E402
from rararl_jax import evaluate as ev  # noqa: E402
from rararl_jax import figures  # noqa: E402
from rararl_jax import learned_premise as lp  # noqa: E402
from rararl_jax import reproduce  # noqa: E402
from rararl_jax._xla import enable_compilation_cache  # noqa: E402
from rararl_jax.rundir import RunDir  # noqa: E402

LABELS = {"none": "no perturbation", "random": "random 1 in 11", "wall_seeker": "wall seeker 1 in 11",
          "advscripted": "advscripted's adversary 1 in 11 (not a gate)"}


def figure(rows, reference, path: Path, title: str) -> None:
    """Per seed, unperturbed total progress and catastrophe reward at every snapshot (symlog catastrophe axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    none = [r for r in rows if r["condition"] == "none"]
    for seed in sorted({r["seed"] for r in none}):
        mine = sorted((r for r in none if r["seed"] == seed), key=lambda r: r["step"])
        steps = [r["step"] for r in mine]
        axes[0].plot(steps, [r["total_progress"] for r in mine], lw=1.2, label=f"seed {seed}")
        axes[1].plot(steps, [r["catastrophe"] for r in mine], lw=1.2, label=f"seed {seed}")
    ref = reference["none"]
    axes[0].axhline(ref["total_progress"], color="k", ls="--", lw=0.9, label="scripted limit driver")
    axes[0].axhline(lp.MIN_PROGRESS_SHARE * ref["total_progress"], color="0.5", ls=":", lw=0.9,
                    label=f"{100 * lp.MIN_PROGRESS_SHARE:.0f}% of it")
    axes[1].axhline(lp.MIN_CATASTROPHE, color="0.5", ls=":", lw=0.9, label=f"gate {lp.MIN_CATASTROPHE:g}")
    figures.symlog_axis(axes[1])  # the project's catastrophe axis: readable at -1000 and at -1
    for ax, name in zip(axes, ("total progress per episode", "catastrophe reward per episode (symlog)")):
        ax.set_xlabel("env steps")
        ax.set_title(name)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", default="paper_state")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--episodes", type=int, default=None, help="evaluation episodes (default: the scale's eval.episodes)")
    p.add_argument("--out", default="runs/learned_premise")
    p.add_argument("--doc", default="docs/learned_premise.md")
    p.add_argument("--no-advscripted", action="store_true", help="skip the advscripted row (and its training)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                   help="shard the seeds over N CPU devices (--seeds a multiple of N; see rararl_jax.sweep.use_cpu_devices)")
    args = p.parse_args()
    if args.cpu_devices is not None:
        from rararl_jax import sweep

        sweep.use_cpu_devices(args.cpu_devices)
    printed = io.StringIO()
    with contextlib.redirect_stdout(_Tee(sys.stdout, printed)):
        verdicts = _run(args)
    stamp = time.strftime("%Y-%m-%d_%H%M")
    if args.doc.startswith("docs/"):
        out = Path("benchmarks/results") / f"learned_premise_{stamp}.txt"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(printed.getvalue())
        print(f"printed output copied to {out}")
    return 0 if all(v["holds"] for v in verdicts) else 1


class _Tee(io.TextIOBase):
    def __init__(self, *streams):
        self.streams = streams

    def write(self, text):
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self):
        for s in self.streams:
            s.flush()


def _training_seconds(run_path: Path) -> float:
    """Wall seconds the run's chunks took (metrics.jsonl, one seed's rows), however many invocations trained it."""
    rows = RunDir(run_path).read_metrics()
    first = min(r["seed"] for r in rows)
    return sum(r["wall_seconds"] for r in rows if r["seed"] == first)


def _run(args) -> list[dict]:
    header()
    enable_compilation_cache()
    out = Path(args.out)
    log = lambda line: print(line, flush=True)  # noqa: E731
    if not reproduce.train_all(args.scale, args.seeds, out, args.overrides, configs=("bsdqn",), log=log):
        raise SystemExit("interrupted: run the same command again to resume")
    train_s = _training_seconds(out / "runs" / "bsdqn")
    attackers = {"wall_seeker": "wall_seeker"}
    if not args.no_advscripted:
        if not reproduce.train_all(args.scale, 1, out, args.overrides, configs=("advscripted",), log=log):
            raise SystemExit("interrupted: run the same command again to resume")
        attackers["advscripted"] = ev.final_adversary(out / "runs" / "advscripted")
    run_dir = RunDir(out / "runs" / "bsdqn")
    config = run_dir.config()
    t1 = time.perf_counter()
    rows = ev.evaluate_run(run_dir.path, None, attackers=attackers, episodes=args.episodes,
                           cache=out / "eval" / "bsdqn", log=log, td_conditions=())
    ref_rows = ev.evaluate_reference(config, None, attackers=attackers, episodes=args.episodes,
                                     cache=out / "eval" / f"{ev.REFERENCE_DRIVER}.json", log=log)
    reference = {r["condition"]: r for r in ref_rows}
    eval_s = time.perf_counter() - t1
    episodes = args.episodes or config.eval.episodes
    verdicts = lp.gates(rows, reference, config.train.total_steps)
    net = build.describe_network(config.protagonist, config.env.obs_type)
    lines = [
        "# The learned-driver premise",
        "",
        f"`python benchmarks/learned_premise.py{_argv()}`, {time.strftime('%Y-%m-%d %H:%M %Z')}, load avg "
        f"{load_avg()}: `bsdqn` at `{config.scale}` ({net}, {config.train.total_steps:,} env steps, "
        f"xi {config.schedule.xi:,}), {args.seeds} seeds vmapped; training {train_s:.0f} s"
        + (f" (and `advscripted`, 1 seed: {_training_seconds(out / 'runs' / 'advscripted'):.0f} s)"
           if not args.no_advscripted else "")
        + " (the runs' own chunk times, summed over resumes and earlier invocations)"
        + f", evaluation {eval_s:.0f} s. Each row: the seeds' means over their last {lp.LAST} snapshots"
        + (f" (each read as the weight average of it and the {config.eval.average_snapshots - 1} before it, "
           f"`eval.average_snapshots`)" if config.eval.average_snapshots > 1 else "")
        + " on the "
        f"{episodes} fixed evaluation episodes of {config.eval.max_steps} steps, with 95% bootstrap intervals "
        "over seeds; the scripted limit driver on the same episodes beside them.",
        "",
        lp.table(rows, reference, labels=LABELS),
        "",
        lp.format_gates(verdicts),
        "",
        f"![learned-driver premise](img/{Path(args.doc).stem}.png)",
        "",
    ]
    text = "\n".join(lines)
    print()
    print(text)
    doc = Path(args.doc)
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(text)
    figure(rows, reference, doc.parent / "img" / f"{doc.stem}.png",
           f"bsdqn at {config.scale}, {args.seeds} seeds, no perturbation, {episodes} fixed episodes per snapshot")
    print(f"wrote {doc} and {doc.parent / 'img' / (doc.stem + '.png')}")
    footer()
    return verdicts


def _argv() -> str:
    return "".join(f" {a}" for a in sys.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())

"""Evaluate a lambda sweep (:mod:`rararl_jax.lambda_sweep`) and write its page, figure and JSON.

Every sweep run is evaluated on the fixed episodes of :mod:`rararl_jax.evaluate` at its last
:data:`WINDOW` snapshots (each read as the run's ``eval.average_snapshots`` weight average), under
``none``, ``random``, the scripted ``wall_seeker`` and ``adversarial``: one fixed trained adversary
for every run (:func:`fixed_adversary`), under both test-time readings (the head mean alone, the
paper's, and the head mean with the risk term, ``eval.risk_term_at_test``). A seed's value is the
mean over the window; per lambda, the mean over seeds with its 95% Student-t interval
(:func:`rararl_jax.stats.t_interval`), and the paired per-seed difference against lambda = 0 of the
same seed numbers (:func:`rararl_jax.stats.paired_t`), with its two-sided t-test p and Holm's
correction over every (lambda, condition) comparison of a config (:func:`holm`).

:func:`evaluate_and_write` writes ``risk_lambda.md``, ``risk_lambda.json`` and ``risk_lambda.png``;
evaluations are cached per run and snapshot (``OUT/eval/READING/RUN/STEP.json``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from rararl_jax import evaluate as ev
from rararl_jax import readings, stats
from rararl_jax.readings import READINGS, WINDOW, per_seed
from rararl_jax.stats import holm  # re-exported: the one implementation is stats.holm
from rararl_jax.names import SWEEP_ADV_CONFIG as ADV_CONFIG
from rararl_jax.names import sweep_run_name as run_name
from rararl_jax.mdtable import markdown_table
from rararl_jax.rundir import RunDir, read_metrics

CONDITIONS = ("none", "random", "wall_seeker", "adversarial")
METRICS = ("catastrophe", "total_progress", "crashed")
DIAGNOSTICS = ("risk_term", "action_gap", "risk_flip")
ADVERSARY_LAMBDA = 0.1  # the fixed adversary: the final one of bsdqnadvriskaverse at lambda 0.1, seed 0


def fixed_adversary(out: Path, points: Sequence[tuple[str, float]]) -> ev.TrainedAgent:
    """The ``adversarial`` condition's perturber for every run: the final adversary (seed 0) of the
    sweep's ``bsdqnadvriskaverse`` run at lambda 0.1 (the paper's), else of its first adversarial run."""
    lams = [lam for name, lam in points if name == ADV_CONFIG]
    if not lams:
        raise FileNotFoundError("the sweep has no bsdqnadvriskaverse run to take a trained adversary from")
    lam = ADVERSARY_LAMBDA if ADVERSARY_LAMBDA in lams else lams[0]
    return ev.final_adversary(out / "runs" / run_name(ADV_CONFIG, lam))


def evaluate_sweep(out: Path, points: Sequence[tuple[str, float]], adversary: Any, *,
                   log: Callable[[str], None] = print) -> list[dict]:
    """Rows (``evaluate_run``'s, plus ``label`` = the run's name and ``reading``) of every run's window
    snapshots, seeds and conditions, under both readings (:func:`rararl_jax.readings.evaluate_readings`)."""
    runs = {run_name(name, lam): [out / "runs" / run_name(name, lam)] for name, lam in points}
    return readings.evaluate_readings(runs, adversary, attackers={"wall_seeker": "wall_seeker"}, window=WINDOW,
                                      cache=out / "eval", log=log)


def summarize(rows: Sequence[Mapping[str, Any]], points: Sequence[tuple[str, float]]) -> dict:
    """``{config: {lambda: {reading: {condition: cell}}}}``; a cell holds, per metric, the t-interval
    over seeds, the per-seed values and, against lambda = 0, the paired t-interval, p and Holm's p."""
    table: dict = {}
    for name, lam in points:
        run = run_name(name, lam)
        base = run_name(name, 0.0) if (name, 0.0) in points else None  # rows' labels are run names
        for reading in READINGS:
            for cond in CONDITIONS:
                cell: dict[str, Any] = {}
                for key in (*METRICS, *(f"protagonist_{d}" for d in DIAGNOSTICS),
                            *(f"adversary_{d}" for d in DIAGNOSTICS)):
                    seeds = per_seed(rows, run, reading, cond, key)
                    finite = [v for v in seeds.values() if not math.isnan(v)]
                    entry: dict[str, Any] = {"per_seed": seeds,
                                             "interval": stats.t_interval(finite) if finite else None}
                    if base is not None and base != run and key in METRICS:
                        ref = per_seed(rows, base, reading, cond, key)
                        iv = stats.paired_t(seeds, ref)
                        shared = [s for s in seeds if s in ref]
                        entry["diff"] = iv
                        entry["p"] = stats.t_pvalue([seeds[s] - ref[s] for s in shared]) if iv else None
                    cell[key] = entry
                table.setdefault(name, {}).setdefault(lam, {}).setdefault(reading, {})[cond] = cell
    for name, by_lam in table.items():  # Holm over every (lambda, condition) of a config, per metric and reading
        for reading in READINGS:
            for key in METRICS:
                ps = {(lam, c): by_lam[lam][reading][c][key]["p"] for lam in by_lam for c in CONDITIONS
                      if by_lam[lam][reading][c][key].get("p") is not None}
                for (lam, c), q in holm(ps).items():
                    by_lam[lam][reading][c][key]["holm"] = q
    return table


def training_diagnostics(out: Path, points: Sequence[tuple[str, float]], fraction: float = 1 / 3) -> dict:
    """``{config: {lambda: {AGENT_KEY: mean over seeds}}}`` of the metrics rows' risk diagnostics over the
    last ``fraction`` of training (the chunks after step (1 - fraction) x total)."""
    table: dict = {}
    for name, lam in points:
        run = RunDir(out / "runs" / run_name(name, lam))
        rows = read_metrics(run.path)
        last = max(r["step"] for r in rows)
        late = [r for r in rows if r["step"] > (1 - fraction) * last]
        cell = {}
        for agent in ("protagonist", "adversary"):
            for d in DIAGNOSTICS:
                vals = [r.get(f"{agent}_{d}") for r in late]
                vals = [float(v) for v in vals if v is not None and not math.isnan(float(v))]
                if vals:
                    cell[f"{agent}_{d}"] = float(np.mean(vals))
        cell["train_seconds"] = float(sum(r["wall_seconds"] for r in rows if r["seed"] == rows[0]["seed"]))
        table.setdefault(name, {})[lam] = cell
    return table


def fmt_iv(iv: stats.Interval | None, digits: int = 2, pct: bool = False) -> str:
    if iv is None:
        return "—"
    k = 100.0 if pct else 1.0
    if iv.n < 2:
        return f"{k * iv.mean:.{digits}f}"
    return f"{k * iv.mean:+.{digits}f} [{k * iv.lo:+.{digits}f}, {k * iv.hi:+.{digits}f}]"


def verdict(entry: Mapping[str, Any], higher_is_better: bool = True) -> str:
    """"better" / "worse" when the paired t-interval against lambda = 0 excludes 0, else "no clear difference"."""
    iv = entry.get("diff")
    if iv is None or iv.n < 2:
        return "—"
    if iv.lo > 0:
        return "better" if higher_is_better else "worse"
    if iv.hi < 0:
        return "worse" if higher_is_better else "better"
    return "no clear difference"


def answers(table: Mapping, reading: bool = False) -> list[str]:
    """The plain answer, computed: per config, the lambdas and conditions where the risk term made the driver
    more robust (paired t-interval of the catastrophe difference against lambda = 0 above 0), less robust
    (below 0), and what it cost in progress there."""
    lines = []
    for name, by_lam in table.items():
        better, worse = [], []
        for lam in by_lam:
            if lam == 0.0:
                continue
            for c in CONDITIONS:
                cat = by_lam[lam][reading][c]["catastrophe"]
                prog = by_lam[lam][reading][c]["total_progress"]
                v = verdict(cat)
                text = (f"λ = {lam:g}, {c}: catastrophe {fmt_iv(cat.get('diff'))} (Holm p {cat.get('holm', 1):.2g}), "
                        f"progress {fmt_iv(prog.get('diff'), 0)}")
                (better if v == "better" else worse if v == "worse" else []).append(text)
        lines.append(f"- **{name}**: more robust than λ = 0 (paired 95% t-interval of the catastrophe reward "
                     f"above 0) in {len(better)} of {sum(1 for lam in by_lam if lam) * len(CONDITIONS)} "
                     "(λ, condition) cells" + (": " + "; ".join(better) if better else "") + ". Less robust in "
                     f"{len(worse)}" + (": " + "; ".join(worse) if worse else "") + ".")
    return lines


def _table_lines(by_lam: Mapping, reading: bool, key: str, digits: int, pct: bool = False) -> list[str]:
    header = ["λ", *(f"{c}" for c in CONDITIONS), *(f"Δ {c} vs λ = 0" for c in CONDITIONS)]
    rows = []
    for lam, cells in by_lam.items():
        level = [fmt_iv(cells[reading][c][key]["interval"], digits, pct) for c in CONDITIONS]
        diff = ["" if lam == 0.0 else fmt_iv(cells[reading][c][key].get("diff"), digits, pct)
                + ("" if lam == 0.0 or cells[reading][c][key].get("holm") is None
                   else f" (Holm p {cells[reading][c][key]['holm']:.2g})") for c in CONDITIONS]
        rows.append([f"{lam:g}", *level, *diff])
    return markdown_table(header, rows)


def _diag_lines(table: Mapping, train: Mapping) -> list[str]:
    header = ["config", "λ", "train: risk term", "train: action gap", "train: flipped (%)",
              *(f"test {c}: risk term · gap · flipped (%)" for c in ("none", "adversarial"))]
    rows = []
    for name, by_lam in table.items():
        for lam, cells in by_lam.items():
            t = train.get(name, {}).get(lam, {})
            test = []
            for c in ("none", "adversarial"):
                cell = cells[False][c]
                iv = [cell[f"protagonist_{d}"]["interval"] for d in DIAGNOSTICS]
                test.append(" · ".join("—" if v is None else
                                       (f"{100 * v.mean:.2f}" if d == "risk_flip" else f"{v.mean:.4f}")
                                       for v, d in zip(iv, DIAGNOSTICS)))
            fmt = lambda k, m=1.0, d=4: "—" if k not in t else f"{m * t[k]:.{d}f}"  # noqa: E731
            rows.append([name, f"{lam:g}", fmt("protagonist_risk_term"), fmt("protagonist_action_gap"),
                         fmt("protagonist_risk_flip", 100.0, 2), *test])
    return markdown_table(header, rows, "llrrrrr")


def _json_safe(x: Any) -> Any:
    if isinstance(x, stats.Interval):
        return {"mean": x.mean, "lo": x.lo, "hi": x.hi, "n": x.n}
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and math.isnan(x):
        return None
    return x


def plot(table: Mapping, train: Mapping, path: str | Path) -> str:
    """Catastrophe reward and progress per episode (head-mean reading, mean over seeds with 95% t-intervals)
    and the share of flipped greedy choices, against lambda, one column per config."""
    from matplotlib.figure import Figure

    names = list(table)
    fig = Figure(figsize=(6.2 * len(names), 10))
    axes = np.asarray(fig.subplots(3, len(names), squeeze=False))
    colors = {"none": "tab:blue", "random": "tab:orange", "wall_seeker": "tab:purple", "adversarial": "tab:red"}
    for j, name in enumerate(names):
        lams = list(table[name])
        x = np.arange(len(lams))
        for row, key in enumerate(("catastrophe", "total_progress")):
            ax = axes[row, j]
            for k, c in enumerate(CONDITIONS):
                ivs = [table[name][lam][False][c][key]["interval"] for lam in lams]
                m = np.array([iv.mean for iv in ivs])
                err = np.array([[iv.mean - iv.lo for iv in ivs], [iv.hi - iv.mean for iv in ivs]])
                ax.errorbar(x + (k - 1.5) * 0.08, m, yerr=err, fmt="o-", ms=4, capsize=3, color=colors[c], label=c)
            ax.set_xticks(x, [f"{lam:g}" for lam in lams])
            ax.grid(alpha=0.3)
            ax.set_ylabel("catastrophe reward per episode" if key == "catastrophe" else "total progress per episode")
            if row == 0:
                ax.set_title(f"{name}: last {WINDOW} snapshots, {ivs[0].n} seeds, head-mean reading", fontsize=10)
        ax = axes[2, j]
        flips = [100 * train.get(name, {}).get(lam, {}).get("protagonist_risk_flip", math.nan) for lam in lams]
        test = [100 * table[name][lam][False]["none"]["protagonist_risk_flip"]["interval"].mean
                if table[name][lam][False]["none"]["protagonist_risk_flip"]["interval"] else math.nan for lam in lams]
        ax.plot(x, flips, "s-", color="black", label="training (last third, drawn head)")
        ax.plot(x, test, "o--", color="tab:blue", label="test, none (head mean)")
        ax.set_xticks(x, [f"{lam:g}" for lam in lams])
        ax.set_xlabel("λ (risk coefficient; lambda_P = lambda_A for bsdqnadvriskaverse)")
        ax.set_ylabel("greedy choices flipped by the term (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=90, format="png")
    return str(path)


def write_page(out: Path, rows: Sequence[Mapping[str, Any]], table: Mapping, train: Mapping, adversary: Any,
               page: Path, figure: Path, meta: Mapping[str, Any]) -> Path:
    """``risk_lambda.md``: what ran, the answer, the tables against lambda, the diagnostics, both readings."""
    seeds = next(iter(next(iter(next(iter(table.values())).values()))[False].values()))["catastrophe"]["per_seed"]
    trained = ", ".join(f"{n} at λ ∈ {{{', '.join(format(x, 'g') for x in table[n])}}}" for n in table)
    lines = ["# What the risk term does on this reward: a lambda sweep", "",
             f"{meta.get('date', '')}, {meta.get('machine', '')}; commit {meta.get('commit', '?')}. Command: "
             f"`{meta.get('command', '')}`.", "",
             f"Training: {trained}; "
             f"{len(seeds)} seeds per λ (seed numbers {', '.join(map(str, seeds))}, the same keys at every λ, so "
             "the differences against λ = 0 are paired by seed); scale "
             f"`{meta.get('scale', '?')}` ({meta.get('total_steps', 0):,} env steps, xi = {meta.get('xi', 0):,}). "
             f"Training wall time: {meta.get('train_wall', '?')}. Evaluation: the last {WINDOW} snapshots "
             "(each the weight average of 3), the 32 fixed episodes of 1000 steps, one perturbation after every 10 "
             f"protagonist actions; `adversarial` is one fixed trained adversary for every run "
             f"({adversary.source}). A seed's value is its mean over the {WINDOW} snapshots; cells are the mean over "
             "seeds [95% Student-t interval]; Δ is the paired per-seed difference against λ = 0 of the same "
             "seeds [95% t-interval], with the two-sided t-test's p after Holm's correction over the config's "
             f"{len(CONDITIONS)} conditions × λ values (per metric). Exploratory: nothing here was planned "
             "beyond the sweep's own design.", "", "## The answer (head-mean reading, catastrophe reward)", ""]
    lines += answers(table) + ["", f"![risk lambda]({Path(os.path.relpath(figure, page.parent)).as_posix()})", ""]
    for name, by_lam in table.items():
        lines += [f"## {name}", "", "Catastrophe reward per episode (higher is better):", ""]
        lines += _table_lines(by_lam, False, "catastrophe", 2)
        lines += ["", "Total progress per episode (eq:reward2):", ""]
        lines += _table_lines(by_lam, False, "total_progress", 0)
        lines += ["", "Share of episodes with a crash (%):", ""]
        lines += _table_lines(by_lam, False, "crashed", 1, pct=True) + [""]
    lines += ["## The risk diagnostics against λ", "",
              "Training: the mean over seeds and over the chunks of the last third of training of each chunk's "
              "median λ Var of the chosen action, median action gap (drawn head) and share of greedy choices the "
              "term flipped (metrics.jsonl `protagonist_risk_term`, `protagonist_action_gap`, "
              "`protagonist_risk_flip`). Test: the same per episode over the protagonist's turns (head mean; "
              "the flip share is what the term would change), mean over episodes, snapshots and seeds.", ""]
    lines += _diag_lines(table, train)
    lines += ["", "## Both test-time readings", "",
              "The same snapshots evaluated on the head mean alone (the paper's reading, the default) and with "
              "the risk term (`eval.risk_term_at_test: true`); catastrophe reward per episode, mean over seeds, "
              "and the paired difference (with term − head mean) [95% t-interval]. The reading applies to every "
              "learned agent in the episode: at λ = 0 the protagonist acts the same under both, but under "
              "`adversarial` the fixed adversary (trained at its own λ) reads its values with or without its term, "
              "so that row can differ.", ""]
    lines += readings.readings_markdown(rows, conditions=CONDITIONS) + [""]
    page.write_text("\n".join(lines))
    return page


def evaluate_and_write(out: str | Path, points: Sequence[tuple[str, float]], *, page: str | Path | None = None,
                       figure: str | Path | None = None, meta: Mapping[str, Any] | None = None,
                       log: Callable[[str], None] = print) -> Path:
    """Evaluate every sweep run (both readings), then write the page, ``risk_lambda.json`` and the figure."""
    out = Path(out)
    page = Path(page) if page else out / "risk_lambda.md"
    figure = Path(figure) if figure else page.parent / "risk_lambda.png"
    adversary = fixed_adversary(out, points)
    rows = evaluate_sweep(out, points, adversary, log=log)
    table = summarize(rows, points)
    train = training_diagnostics(out, points)
    meta = dict(meta or {})
    meta.setdefault("train_wall", f"{sum(c['train_seconds'] for t in train.values() for c in t.values()) / 60:.0f} "
                                  "min of chunks (compiles and evaluation not counted)")
    plot(table, train, figure)
    (page.parent / "risk_lambda.json").write_text(json.dumps(_json_safe(
        {"meta": meta, "adversary": adversary.source, "table": table, "train": train}), indent=1))
    return write_page(out, rows, table, train, adversary, page, figure, meta)


__all__ = ["CONDITIONS", "answers", "evaluate_and_write", "evaluate_sweep", "fixed_adversary", "holm", "plot",
           "summarize", "training_diagnostics", "verdict", "write_page"]

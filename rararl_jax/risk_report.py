"""The report of :mod:`rararl_jax.risk`: ``risk.md``, ``risk.json`` and the two figures.

:func:`write_risk_report` runs :func:`rararl_jax.risk.analyse` and writes, into a results
folder, ``risk.md`` (method, the AUC tables, the trivial predictor beside them, the risk
diagnostics of every config and condition, verdicts), ``risk.json``, ``risk_episode.png``
(the variance along one fixed episode) and ``risk_auc.png``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from rararl_jax import schedule
from rararl_jax.mdtable import markdown_table
from rararl_jax.risk import (ADV_CONFIGS, BASELINE, BASELINE_AGENT, CONDITIONS, CONFIGS, COLORS, EPISODE_CONFIGS,
                             HORIZONS, LABELS, NO_VARIANCE, OWN, RISK_AVERSE_CONFIGS, AUCResult, RiskAnalysis, Trace,
                             analyse, chance_verdict, default_runs, paired_verdict)
from rararl_jax.rundir import RunDir


# --- figures ------------------------------------------------------------------------------------
def episode_choice(traces: Mapping[str, Trace]) -> int:
    """The episode of the variance figure (seed 0 of every run shown): the lowest-index fixed episode
    in which every shown driver has a catastrophe step, else the lowest in which any has one, else 0."""
    crashed = np.stack([t.catastrophe[0].any(axis=0) for t in traces.values()])  # [configs, E]
    for hits in (crashed.all(axis=0), crashed.any(axis=0)):
        if hits.any():
            return int(np.flatnonzero(hits)[0])
    return 0


def plot_episode_variance(traces: Mapping[str, Trace], path: str | Path, episode: int) -> str:
    """Variance of the chosen action along one episode (seed 0), catastrophe steps shaded, one panel per run."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 2.6 * len(traces) + 0.6))
    axes = np.atleast_1d(fig.subplots(len(traces), 1, sharex=True))
    for ax, (name, tr) in zip(axes, traces.items()):
        length = int(tr.length[0, episode])
        t = np.arange(length)
        who, var, cat = tr.who[0, :length], tr.var[0, :length, episode], tr.catastrophe[0, :length, episode]
        prot = who == schedule.PROTAGONIST
        ax.plot(t[prot], var[prot], color="tab:blue", lw=1.0, marker=".", ms=2.5,
                label="protagonist's Var_k Q(s, a) of its action")
        ax.fill_between(t, 0, 1, where=cat, transform=ax.get_xaxis_transform(), color="tab:red", alpha=0.25,
                        step="mid", lw=0, label="catastrophe step")
        ax.plot(t[~prot], np.zeros((~prot).sum()), "|", color="black", ms=6, label="adversary's turn")
        ax.set_title(f"{name} (seed 0), episode {episode}, under the trained adversary", fontsize=10)
        ax.set_ylabel("head variance")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("step")
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    return str(path)


def plot_aucs(results: Sequence[AUCResult], path: str | Path, horizons: Sequence[int] = HORIZONS) -> str:
    """The AUCs per config (mean over seeds, 95% interval), conditions as groups, one panel per horizon."""
    from matplotlib.figure import Figure

    configs = [c for c in CONFIGS if any(r.config == c for r in results)]
    groups = [*CONDITIONS, OWN]
    fig = Figure(figsize=(13, 4.4))
    axes = np.atleast_1d(fig.subplots(1, len(horizons), sharey=True))
    width = 0.8 / len(groups)
    for ax, h in zip(axes, horizons):
        labelled: set[str] = set()
        for i, cfg in enumerate(configs):
            cells = {r.condition: r for r in results if r.config == cfg and r.horizon == h}
            if any(r.note == NO_VARIANCE for r in cells.values()):
                ax.text(i, 0.2, "k = 1:\nno variance", ha="center", va="center", fontsize=8, color="gray")
                continue
            for j, g in enumerate(groups):
                r = cells.get(g)
                if r is None or r.interval is None:
                    continue
                x, iv = i + (j - (len(groups) - 1) / 2) * width, r.interval
                ax.errorbar([x], [iv.mean], yerr=[[iv.mean - iv.lo], [iv.hi - iv.mean]], fmt="o", ms=5,
                            color=COLORS[g], capsize=3, label=None if g in labelled else LABELS[g])
                labelled.add(g)
                ax.scatter([x] * len(r.per_seed), list(r.per_seed.values()), s=6, color=COLORS[g], alpha=0.4)
        ax.axhline(0.5, color="black", lw=0.8, ls="--")
        ax.set_xlim(-0.6, len(configs) - 0.4)
        ax.set_xticks(range(len(configs)))
        ax.set_xticklabels(configs, rotation=20, fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_title(f"catastrophe within the next {h} steps", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[0].set_ylabel("ROC AUC of Var_k Q (mean over seeds)")
    handles, labels = [], []
    for ax in axes:
        for hd, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(hd)
                labels.append(lab)
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.06, right=0.99, top=0.9, bottom=0.25, wspace=0.08)
    fig.savefig(path, dpi=100, format="png")
    return str(path)


# --- the report ---------------------------------------------------------------------------------
def _cell(r: AUCResult | None) -> str:
    if r is None:
        return "—"
    if r.note:
        return r.note
    iv, n = r.interval, len(r.per_seed)
    if iv is None:
        return f"undefined (0/{n} seeds)"
    body = f"{iv.mean:.2f}" if iv.n < 2 else f"{iv.mean:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]"
    return body + (f" ({iv.n}/{n} seeds)" if iv.n < n else "")


def _share(r: AUCResult | None) -> str:
    vals = [] if r is None else [v for v in r.positive_share.values() if not math.isnan(v)]
    return f"{100 * np.mean(vals):.1f}%" if vals else "—"


def _find(results, config, agent, condition, h):
    return next((r for r in results if (r.config, r.agent, r.condition, r.horizon) == (config, agent, condition, h)),
                None)


def _json(r: AUCResult) -> dict:
    iv = r.interval
    nan = lambda v: None if math.isnan(v) else v  # noqa: E731
    return {"config": r.config, "agent": r.agent, "condition": r.condition, "horizon": r.horizon,
            "per_seed": {str(s): nan(v) for s, v in r.per_seed.items()},
            "positive_share": {str(s): nan(v) for s, v in r.positive_share.items()},
            "mean": None if iv is None else iv.mean, "lo": None if iv is None else iv.lo,
            "hi": None if iv is None else iv.hi, "n": 0 if iv is None else iv.n, "note": r.note,
            "verdict": chance_verdict(r)}


METHOD = """\
**Score.** At each of its own turns t, the acting agent's head variance of the action it chose,
Var_k Q(s_t, a_t) = 1/k Σ_i (Q^i(s_t, a_t) − Q̄(s_t, a_t))² over its k heads (eq:valuevar). The agents act as in
`evaluate`: {reading}, each seed with the λ it trained with. `dqn` (k = 1) has no variance and gets no AUC.

**Episodes.** The fixed evaluation episodes of `evaluate` (the same reset keys `start_keys`, rollout key
`EVAL_SEED` = {seed}, {episodes} episodes of at most {max_steps} steps per seed, one perturbation after
every {perturb_every} protagonist actions), final snapshot of every run, every seed. Conditions: **none**;
**random** (a uniformly random action); **trained adversary** ({adversary}); and, for the adversaries of
`bsdqnadv` / `bsdqnadvriskaverse`, **own adversary**: seed s's adversary against seed s's protagonist of
the same run, scored on the adversary's turns.

**Label** at horizon h ∈ {{{horizons}}}: step t is positive when a catastrophe (a step with catastrophe
reward < 0: damage or stuck) happens at one of the steps t, t+1, …, t+h−1 (step t's catastrophe is the
outcome of the action at t). Left out: the 10 steps after each catastrophe step (the car is at the wall,
or bouncing off it, already: the question is whether the variance sees a crash coming, not whether it is high in one), and
steps whose window runs past the end of their episode (t + h > episode length) with no catastrophe in it
(label unknown; an episode that a crash ends keeps the steps before the crash).

**AUC.** Per seed, over all its episodes' labelled turns: the ROC AUC = U / (n_pos · n_neg) with U the
Mann–Whitney statistic, the probability that a positive step's variance exceeds a negative step's, ties
counted 1/2 (0.5 = chance; above 0.5: more variance before catastrophes). Undefined for a seed without
both classes (left out of the mean; the cell then says how many seeds count). Cells: the mean over seeds
with its 95% percentile bootstrap interval over seeds (`stats.bootstrap_interval`; exact enumeration for
up to 6 seeds).

**Verdicts.** *Better than chance*: the interval's lower end is above 0.5 (*worse*: its upper end below
0.5), with at least 2 seeds. *Risk-averse vs bsdqn*: the per-seed difference AUC(risk-averse) − AUC(bsdqn)
over the seeds both have (same seed number, same episodes), mean with its paired bootstrap interval
(`stats.paired_difference`); *higher* when the interval lies above 0, *lower* below, else no clear difference.

**A trivial predictor beside it.** A high AUC alone may only say that the car is visibly in trouble before
a crash. So the same AUC is computed, on the same steps and labels, for the car's distance from the centre
line (|p| over the wall's offset, in the state the protagonist acts on), and the variance's AUC is compared
with it per seed as above (*higher*: the variance tells more about a coming crash than where the car is).
"""


READING_MEAN = ("greedily on the head mean Q̄ alone (the paper's test-time reading, "
                "`eval.risk_term_at_test: false`)")
READING_TERM = ("greedily on the head mean with the training risk term, the protagonist on Q̄ − λ Var, the "
                "adversary on Q̄ + λ Var (`eval.risk_term_at_test: true`)")


def _mean_range(values: Sequence[float], fmt: str) -> str:
    vals = [v for v in values if not math.isnan(v)]
    if not vals:
        return "—"
    body = format(float(np.mean(vals)), fmt)
    return body if len(vals) == 1 else f"{body} ({format(min(vals), fmt)}–{format(max(vals), fmt)})"


def diagnostics_markdown(diagnostics: Sequence[Mapping[str, Any]]) -> list[str]:
    """The risk diagnostics section of ``risk.md``: per config, agent and condition, the median
    lambda Var of the chosen action, the median action gap and the share of flipped greedy choices
    (mean over seeds, with the range over seeds)."""
    lines = ["", "## What the risk term does at test time", ""]
    if not diagnostics:
        return lines + ["No config with an ensemble was scored."]
    lines += ["Per seed over the agent's own turns of every episode (final snapshot): the median of λ Var_k Q of "
              "the chosen action (the risk term), the median gap between the best and second-best head-mean "
              "value (how far the term must move a value to change a choice), and the share of greedy choices "
              "that acting on Q̄ ∓ λ Var instead of Q̄ changes (or, where the agents act on Q̄ alone, would "
              "change). Mean over seeds (range over seeds). λ = 0 gives a term of 0 and no flips.", ""]
    rows = [[d["config"], d["agent"], LABELS.get(d["condition"], d["condition"]),
             _mean_range(d["risk_term"], ".4f"), _mean_range(d["action_gap"], ".4f"),
             _mean_range([100 * v for v in d["risk_flip"]], ".2f")] for d in diagnostics
            if any(not math.isnan(v) for v in d["risk_term"])]
    return lines + markdown_table(["config", "agent", "condition", "risk term λ Var", "action gap",
                                   "flipped choices (%)"], rows, "lllrrr")


def risk_markdown(analysis: RiskAnalysis, figures: Mapping[str, str], horizons: Sequence[int] = HORIZONS,
                  runs_dir: str = "") -> str:
    """The text of ``risk.md`` for an :func:`analyse` result and the figure file names."""
    res, st = analysis.results, analysis.settings
    configs = [c for c in CONFIGS if c in analysis.seeds]
    conds = [c for c in CONDITIONS if any(r.condition == c for r in res)]
    lines = ["# Does the ensemble's variance see the risk?", "",
             f"Runs: `{runs_dir}` (final snapshots; seeds: "
             + ", ".join(f"{c} {len(s)}" for c, s in analysis.seeds.items()) + ").", ""]
    lines += [f"*Note: {n}.*" for n in analysis.notes] + ([""] if analysis.notes else [])
    reading = (READING_TERM if st.get("risk_term_at_test") else READING_MEAN)
    lines += ["## Method", "", METHOD.format(reading=reading, adversary=st.get("adversary") or "none", horizons=", ".join(map(str, horizons)),
                                             **{k: st.get(k, "?") for k in ("seed", "episodes", "max_steps",
                                                                            "perturb_every")}), ""]
    lines += ["## The protagonist's variance", ""]
    for h in horizons:
        lines += [f"ROC AUC of the protagonist's variance for a catastrophe within the next **{h}** steps "
                  "(mean over seeds [95% bootstrap interval]):", ""]
        lines += markdown_table(["config", *(LABELS[c] for c in conds)],
                                [[c, *(_cell(_find(res, c, "protagonist", k, h)) for k in conds)] for c in configs], "l")
        lines.append("")
    lines += ["Share of labelled protagonist turns that are positive (catastrophe within h steps; seed mean), "
              + " · ".join(f"h = {h}" for h in horizons) + ":", ""]
    lines += markdown_table(["config", *(LABELS[c] for c in conds)],
                            [[c, *(" · ".join(_share(_find(res, c, "protagonist", k, h)) for h in horizons)
                                   for k in conds)] for c in configs], "l")
    base = analysis.baselines
    if base:
        lines += ["", "### A trivial predictor beside it", "",
                  "The same AUC, the same steps and labels, with the car's distance from the centre line "
                  "(|p| over the wall's offset, in the state the protagonist acts on) as the score instead "
                  "of the variance: what the position alone says about a coming crash "
                  + " · ".join(f"h = {h}" for h in horizons) + ":", ""]
        lines += markdown_table(["config", *(LABELS[c] for c in conds)],
                                [[c, *(" · ".join(_cell(_find(base, c, BASELINE_AGENT, k, h)) for h in horizons)
                                       for k in conds)] for c in configs], "l")
    adv = [c for c in ADV_CONFIGS if any(r.config == c and r.agent == "adversary" for r in res)]
    lines += ["", "## The adversary's variance", ""]
    if adv:
        lines += ["ROC AUC of each seed's adversary's variance at its own turns, against its own run's "
                  "protagonist (share of positive turns after the AUC):", ""]
        lines += markdown_table(["config", *(f"h = {h}" for h in horizons)],
                                [[c, *(f"{_cell(r)} · {_share(r)}" for h in horizons
                                       for r in [_find(res, c, "adversary", OWN, h)])] for c in adv], "l")
    else:
        lines.append("No adversarial run with a learned adversary.")
    lines += diagnostics_markdown(analysis.diagnostics)
    lines += ["", "## Figures", ""]
    if "episode" in figures:
        lines += [f"![variance along an episode]({figures['episode']})", "",
                  f"*The protagonist's variance of its chosen action along fixed episode {figures['episode_index']} "
                  "(seed 0 of each run, under the trained adversary); red: catastrophe steps; ticks: the "
                  "adversary's turns. The episode is chosen by a rule (`risk.episode_choice`): the lowest-index "
                  "fixed episode in which every shown driver has a catastrophe, else the lowest in which any "
                  "has one, else episode 0.*", ""]
    lines += [f"![AUCs per config]({figures['auc']})", "",
              "*ROC AUC per config and condition (dot: mean over seeds, bar: 95% bootstrap interval, faint "
              "dots: seeds); dashed: chance (0.5).*", ""]
    lines += ["## What the numbers say", ""]
    for h in horizons:
        cells = [r for r in res if r.horizon == h and not r.note]
        better = [r for r in cells if chance_verdict(r) == "better than chance"]
        lines.append(f"**Horizon {h}.** The variance predicts a catastrophe better than chance in "
                     f"{len(better)} of {len(cells)} cells with variance.")
        for r in res:
            if r.horizon == h:
                verdict = chance_verdict(r)
                lines.append(f"- {r.config}, {r.agent}, {LABELS[r.condition]}: {verdict}"
                             + ("." if r.note or r.interval is None else f" ({_cell(r)})."))
        against = [paired_verdict(r, b)[0] for r in res if r.horizon == h and r.agent == "protagonist"
                   and not r.note for b in [_find(analysis.baselines, r.config, BASELINE_AGENT, r.condition, h)]
                   if b is not None]
        if against:
            lines.append(f"- Against the trivial predictor (|offset|, same steps, paired over seeds): the variance's "
                         f"AUC is higher in {against.count('higher')}, lower in {against.count('lower')} of "
                         f"{len(against)} protagonist cells.")
        compared = []
        for cfg in RISK_AVERSE_CONFIGS:
            for cond in conds:
                a, b = _find(res, cfg, "protagonist", cond, h), _find(res, BASELINE, "protagonist", cond, h)
                if a is None or b is None:
                    continue
                verdict, iv = paired_verdict(a, b)
                compared.append(verdict)
                diff = "" if iv is None or iv.n < 2 else \
                    f" (AUC difference {iv.mean:+.3f} [{iv.lo:+.3f}, {iv.hi:+.3f}] over {iv.n} paired seeds)"
                lines.append(f"- {cfg} vs {BASELINE}, {LABELS[cond]}: the risk-averse protagonist's AUC: "
                             f"{verdict}{diff}.")
        if compared:
            lines.append(f"- Risk-averse vs {BASELINE}: higher in {compared.count('higher')}, lower in "
                         f"{compared.count('lower')} of {len(compared)} comparisons.")
        lines.append("")
    return "\n".join(lines)


def write_risk_report(results_dir: str | Path, runs_dir: str | Path | None = None, *,
                      episodes: int | None = None, max_steps: int | None = None,
                      horizons: Sequence[int] = HORIZONS, log: Callable[[str], None] = print,
                      runs_of: Callable[[Path, str], Sequence[RunDir]] | None = None) -> Path:
    """Analyse the runs and write ``risk.md``, ``risk.json``, ``risk_episode.png``, ``risk_auc.png`` in ``results_dir``.

    ``runs_dir`` defaults to :func:`default_runs`; ``episodes`` / ``max_steps`` to each config's eval section;
    ``runs_of`` as in :func:`analyse`.
    Returns the path of ``risk.md``.
    """
    results_dir = Path(results_dir)
    runs_dir = default_runs(results_dir) if runs_dir is None else Path(runs_dir)
    analysis = analyse(runs_dir, episodes=episodes, max_steps=max_steps, horizons=horizons, log=log,
                       runs_of=runs_of)
    results_dir.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Any] = {"auc": Path(plot_aucs(analysis.results, results_dir / "risk_auc.png", horizons)).name}
    if analysis.traces:
        shown = {c: analysis.traces[c] for c in EPISODE_CONFIGS if c in analysis.traces}
        figs["episode_index"] = episode_choice(shown)
        figs["episode"] = Path(plot_episode_variance(shown, results_dir / "risk_episode.png",
                                                     figs["episode_index"])).name
    (results_dir / "risk.json").write_text(json.dumps(
        {"settings": analysis.settings, "runs": str(runs_dir), "notes": analysis.notes,
         "horizons": list(horizons), "episode_figure": figs.get("episode_index"),
         "results": [_json(r) for r in analysis.results],
         "baselines": [_json(r) for r in analysis.baselines],
         "diagnostics": [{k: ([None if math.isnan(x) else x for x in v] if isinstance(v, list) and k != "seeds"
                              else v) for k, v in d.items()} for d in analysis.diagnostics]}, indent=1))
    path = results_dir / "risk.md"
    path.write_text(risk_markdown(analysis, figs, horizons, str(runs_dir)))
    log(f"wrote {path}")
    return path


__all__ = ["episode_choice", "plot_aucs", "plot_episode_variance", "risk_markdown", "write_risk_report"]

"""Does the ensemble's variance see the risk? The head variance as a predictor of catastrophes (issue 21).

For each config's final protagonists (every seed), on the fixed evaluation
episodes of :mod:`rararl_jax.evaluate` (:func:`~rararl_jax.evaluate.evaluation_env`,
:func:`~rararl_jax.evaluate.start_keys`, ``EVAL_SEED``), under ``none``,
``random`` and ``adversarial`` (the final adversary of ``bsdqnadvriskaverse``,
seed 0, as in ``reproduce``), and for the learned adversaries of ``bsdqnadv``
and ``bsdqnadvriskaverse`` against their own protagonists (seed s against
seed s, condition ``own adversary``):

* **score**: the acting agent's head variance of the action it chose,
  ``Var_k Q(s_t, a_t)`` (1/k, eq. 5), at its own turns;
* **label** at horizon h: a catastrophe (a step whose catastrophe reward is
  < 0) among steps ``t, t+1, ..., t+h-1`` (step t's catastrophe is the outcome
  of the action at t). Left out: the :data:`AFTERMATH` = 10 steps after each
  catastrophe step (the car is at the wall, or bouncing off it, already: the
  AUC is about seeing a crash coming, not being in one), and a step whose
  window runs past its episode's end (``t + h > length``) without a
  catastrophe in it (its label is unknown; an episode that a crash
  ends keeps the steps before the crash);
* **AUC**: the ROC AUC of the score for the label, i.e. the Mann-Whitney
  probability that a positive step's variance is above a negative step's, ties
  counted 1/2 (:func:`roc_auc`); per seed over all its episodes' labelled
  steps, undefined for a seed without both classes. Then the mean over seeds
  with the 95% bootstrap interval over seeds (:func:`rararl_jax.stats.bootstrap_interval`).

The episodes are run by this module's own program (:func:`record_episodes`),
the evaluation's loop (:func:`rararl_jax.episodes.run_episodes`: the same reset
keys, key splits and turn step with the evaluation's greedy head-mean actors,
:meth:`rararl_jax.evaluate.Side.actor`) that also records the acting agent's
variance; its episodes are those of ``evaluate`` (tests/test_risk.py).
:func:`write_risk_report` writes ``risk.md``, ``risk.json``, ``risk_episode.png``
and ``risk_auc.png``. CLI: ``python -m rararl_jax.risk RESULTS_DIR [--runs RUNS_DIR] [--episodes N]``.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import evaluate as ev
from rararl_jax import names, rollout, schedule, stats
from rararl_jax._xla import jit
from rararl_jax.agent import ensemble
from rararl_jax.rundir import RunDir

CONFIGS = names.CONFIG_ORDER
ADV_SOURCE = "bsdqnadvriskaverse"  # whose final adversary (seed 0) is the ``adversarial`` condition
ADV_CONFIGS = ("bsdqnadv", "bsdqnadvriskaverse")  # whose own adversaries' variance is scored
RISK_AVERSE_CONFIGS = ("bsdqnrandriskaverse", "bsdqnadvriskaverse")  # compared with BASELINE
BASELINE = "bsdqn"
CONDITIONS = names.PAPER_CONDITIONS
OWN = "own adversary"  # the adversary's condition: each seed against its own run's protagonist
HORIZONS = (10, 30)
EPISODE_CONFIGS = ("bsdqn", "bsdqnadvriskaverse")  # the variance-along-an-episode figure
NO_VARIANCE = "no variance (k = 1)"
LABELS = {"none": "none", "random": "random", "adversarial": "trained adversary", OWN: "adversary's own variance"}
COLORS = {"none": "tab:blue", "random": "tab:orange", "adversarial": "tab:red", OWN: "black"}


class Trace(NamedTuple):
    """What :func:`record_episodes` records, numpy, axes [S seeds, T steps, E episodes].

    Attributes:
      who: int32 [S, T], who acted at step t (``schedule.PROTAGONIST`` / ``ADVERSARY``).
      var: float32 [S, T, E], the acting agent's head variance of its chosen action
        (NaN at a random perturber's turns).
      catastrophe: bool [S, T, E], step t's catastrophe reward < 0 (False after the episode ended).
      alive: bool [S, T, E], step t belongs to the episode.
      offset: float32 [S, T, E], the car's distance from the centre line over the
        wall's (``|p| / wall_offset``) in the state step t acts on: the trivial
        predictor the variance is compared with (None when not recorded).
    """

    who: np.ndarray
    var: np.ndarray
    catastrophe: np.ndarray
    alive: np.ndarray
    offset: np.ndarray | None = None

    @property
    def length(self) -> np.ndarray:
        """Episode lengths [S, E]."""
        return self.alive.sum(axis=1)


class AUCResult(NamedTuple):
    """One table cell: an agent's AUC per seed and its mean over seeds.

    Attributes:
      config, agent ("protagonist" | "adversary"), condition, horizon: what is scored.
      per_seed: ``{seed: AUC}``, NaN where a seed's labelled steps lack one class.
      positive_share: ``{seed: share of labelled steps that are positive}``.
      interval: mean over the seeds with an AUC and its 95% bootstrap interval; None if none has one.
      note: ``NO_VARIANCE`` for k = 1 (then no AUC), else "".
    """

    config: str
    agent: str
    condition: str
    horizon: int
    per_seed: dict
    positive_share: dict
    interval: stats.Interval | None
    note: str = ""


# --- AUC and labels -----------------------------------------------------------------------------
def roc_auc(scores: Sequence[float], labels: Sequence[bool]) -> float:
    """ROC AUC = Mann-Whitney U / (n_pos n_neg): P(score_pos > score_neg) + 1/2 P(equal).

    Midranks over all scores (ties share their mean rank), so tied pairs count 1/2.
    NaN when there are no positives or no negatives.
    """
    s = np.asarray(scores, np.float64).reshape(-1)
    y = np.asarray(labels, bool).reshape(-1)
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} differ in shape")
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return math.nan
    order = np.argsort(s, kind="mergesort")
    sorted_s = s[order]
    first = np.r_[True, sorted_s[1:] != sorted_s[:-1]]
    group = np.cumsum(first) - 1
    starts = np.flatnonzero(first)
    ends = np.r_[starts[1:], s.size]
    mid = (starts + ends + 1) / 2.0  # mean of the 1-based ranks start+1 .. end
    ranks = np.empty(s.size)
    ranks[order] = mid[group]
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


#: The trivial predictor's name in :attr:`RiskAnalysis.baselines`: the car's distance from the centre line.
BASELINE_AGENT = "|offset|"
#: Steps after a catastrophe step that are left out of the AUC (the car is still at or off the wall).
AFTERMATH = 10

def catastrophe_within(catastrophe: Any, horizon: int, length: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Labels of a catastrophe within the next ``horizon`` steps, and where they are defined.

    Args:
      catastrophe: bool [T, ...], step t had a catastrophe.
      horizon: h >= 1.
      length: episode lengths [...] (default T for all).

    Returns:
      ``(labels, valid)``, bool [T, ...]: ``labels[t]`` = any catastrophe in steps
      ``t .. t+h-1``; ``valid[t]``: the label is known (the window ends inside the
      episode, ``t + h <= length``, or holds a catastrophe) and none of the
      :data:`AFTERMATH` steps before t was a catastrophe (the car is not at the
      wall, or bouncing off it, already).
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    c = np.asarray(catastrophe, bool)
    t = c.shape[0]
    cs = np.concatenate([np.zeros((1, *c.shape[1:]), np.int64), np.cumsum(c, axis=0)], axis=0)
    steps = np.arange(t)
    labels = (cs[np.minimum(steps + horizon, t)] - cs[:t]) > 0
    length = np.full(c.shape[1:], t) if length is None else np.asarray(length)
    whole = steps.reshape(t, *([1] * (c.ndim - 1))) + horizon <= length[None]
    # a catastrophe among the AFTERMATH steps before t: the car is at the wall, or bouncing off it
    recent = cs[:t] - cs[np.maximum(steps - AFTERMATH, 0)] > 0
    return labels, (whole | labels) & ~recent


def seed_aucs(trace: Trace, agent_id: int, horizon: int) -> tuple[list[float], list[float]]:
    """Per seed: the AUC of ``agent_id``'s variance at its labelled turns, and the share of positives."""
    aucs, shares = [], []
    for s in range(trace.var.shape[0]):
        labels, valid = catastrophe_within(trace.catastrophe[s], horizon, trace.length[s])
        mask = valid & trace.alive[s] & (trace.who[s] == agent_id)[:, None]
        aucs.append(roc_auc(trace.var[s][mask], labels[mask]))
        shares.append(float(labels[mask].mean()) if mask.any() else math.nan)
    return aucs, shares


def summarize(config: str, agent: str, condition: str, horizon: int, seeds: Sequence[int],
              aucs: Sequence[float], shares: Sequence[float], note: str = "") -> AUCResult:
    """An :class:`AUCResult`: the mean over the seeds with an AUC and its bootstrap interval."""
    if note:  # no variance (k = 1): no AUC at all, never a tie-only 0.5
        aucs = [math.nan] * len(seeds)
    defined = [a for a in aucs if not math.isnan(a)]
    interval = stats.bootstrap_interval(defined) if defined else None
    return AUCResult(config, agent, condition, horizon, dict(zip(seeds, map(float, aucs))),
                     dict(zip(seeds, map(float, shares))), interval, note)


# --- the episodes -------------------------------------------------------------------------------
@functools.lru_cache(maxsize=32)
def _program(env: Any, protagonist: ev.Side, perturber: ev.Side | None, episodes: int, max_steps: int,
             perturb_every: int, adv_per_seed: bool) -> Callable:
    """``fn(prot_params [S], prot_lambda [S], adv_params, adv_lambda, starts, key) -> Trace leaves``, jitted.

    The loop of :func:`rararl_jax.episodes.run_episodes` (same resets, key splits and
    turn step), recording the acting agent's variance of its chosen action. The
    perturber's params and lambda carry the seed axis when ``adv_per_seed``.
    """
    learned_perturber = perturber is not None and perturber.name == "network"

    def chosen_var(network, params, obs, actions):
        var = ensemble.head_variance(network.apply(params, obs))  # [E, A]
        return jnp.take_along_axis(var, actions[:, None], axis=1)[:, 0]

    def one(prot_params, prot_lambda, adv_params, adv_lambda, starts, key):
        prot = protagonist.actor(env, prot_params, prot_lambda)
        pert = None if perturber is None else perturber.actor(env, adv_params, adv_lambda)
        keys = jax.random.split(key, episodes + 1)  # as run_episodes: keys[0] drives the actors
        state = jax.vmap(env.reset)(starts)
        turns = schedule.Turns(0, perturb_every, 1, None if perturber is None else schedule.ADVERSARY)

        def body(carry, t):
            st, alive, k = carry
            k, k_p, k_a = jax.random.split(k, 3)
            step = rollout.turn(env, turns, t, st, prot, pert, (k_p, k_a))
            own = lambda: chosen_var(protagonist.network, prot_params, st.obs, step.actions)  # noqa: E731
            if learned_perturber:
                other = lambda: chosen_var(perturber.network, adv_params, st.obs, step.actions)  # noqa: E731
            else:
                other = lambda: jnp.full((episodes,), jnp.nan, jnp.float32)  # noqa: E731
            var = jax.lax.cond(step.who == schedule.PROTAGONIST, own, other)
            cat = (step.state.metrics["catastrophe"] < 0) & (alive > 0)
            off = jnp.abs(st.pipeline_state.offset) / env.track.wall_offset
            out = (step.who, var.astype(jnp.float32), cat, alive > 0, off.astype(jnp.float32))
            return (step.state, alive * (1.0 - step.state.done), k), out

        carry0 = (state, jnp.ones((episodes,), jnp.float32), keys[0])
        _, out = jax.lax.scan(body, carry0, jnp.arange(max_steps))
        return out

    axis = 0 if adv_per_seed else None
    return jit(jax.vmap(one, in_axes=(0, 0, axis, axis, None, None)))


def record_episodes(config: Any, prot_params: Any, prot_lambda: Any, adversary: Any = None, *,
                    episodes: int | None = None, max_steps: int | None = None,
                    perturb_every: int | None = None, adv_per_seed: bool = False) -> Trace:
    """Run a config's protagonists (stacked params [S]) on the fixed evaluation episodes, recording variances.

    Args:
      config: the protagonists' run config (its env, network and eval section).
      prot_params, prot_lambda: stacked protagonist params and lambdas [S].
      adversary: None (condition ``none``), ``"random"``, or a
        :class:`~rararl_jax.evaluate.TrainedAgent` adversary (its params [S] with ``adv_per_seed``).
      episodes, max_steps, perturb_every: default the config's ``eval`` section, as ``evaluate``.
    """
    episodes = episodes or config.eval.episodes
    max_steps = max_steps or config.eval.max_steps
    perturb_every = perturb_every or config.eval.perturb_every
    env = ev.evaluation_env(config, max_steps)
    if adversary is None:
        pert, adv_params, adv_lambda = None, None, None
    elif adversary == "random":
        pert, adv_params, adv_lambda = ev.Side("random"), None, None
    else:
        pert = ev.Side.learner(adversary.config, "adversary")
        adv_params, adv_lambda = adversary.params, np.asarray(adversary.risk_lambda, np.float32)
    fn = _program(env, ev.Side.learner(config, "protagonist"), pert, episodes, max_steps, perturb_every,
                  adv_per_seed)
    who, var, cat, alive, off = jax.device_get(fn(prot_params, np.asarray(prot_lambda, np.float32), adv_params,
                                                  adv_lambda, ev.start_keys(env, episodes),
                                                  jax.random.key(ev.EVAL_SEED)))
    return Trace(np.asarray(who), np.asarray(var), np.asarray(cat, bool), np.asarray(alive, bool), np.asarray(off))


# --- every config -------------------------------------------------------------------------------
class RiskAnalysis(NamedTuple):
    """Everything the report shows: the AUC cells, the traces of the episode figure, the settings."""

    results: list
    traces: dict  # {config: Trace} under the trained adversary, for EPISODE_CONFIGS
    seeds: dict  # {config: [seed, ...]}
    settings: dict
    notes: list
    baselines: list = []  # AUCResults of the trivial predictor (agent BASELINE_AGENT), protagonist turns


def analyse(runs_dir: str | Path, *, episodes: int | None = None, max_steps: int | None = None,
            horizons: Sequence[int] = HORIZONS, configs: Sequence[str] = CONFIGS,
            log: Callable[[str], None] = print,
            runs_of: Callable[[Path, str], Sequence[RunDir]] | None = None) -> RiskAnalysis:
    """The AUCs of every config's final protagonists and of the adversarial configs' own adversaries.

    ``runs_of(runs_dir, name)``: the run directories that hold config ``name``'s seeds (default:
    ``runs_dir/NAME`` alone; ``reproduce`` and the risk CLI pass :func:`~rararl_jax.reproduce.seed_runs`,
    so that seeds added to a finished sweep in ``NAME+seeds..`` runs are scored too). Every seed of
    every run is one seed.
    """
    runs_dir = Path(runs_dir)
    runs_of = runs_of or (lambda runs, name: [RunDir(runs / name)])
    kw = {"episodes": episodes, "max_steps": max_steps}
    notes: list[str] = []
    adversary = None
    if RunDir(runs_dir / ADV_SOURCE).is_run():
        adversary = ev.final_adversary(runs_dir / ADV_SOURCE)
    else:
        notes.append(f"no `{ADV_SOURCE}` run in {runs_dir}: no `adversarial` condition")
    results, baselines, traces, seeds_of, settings = [], [], {}, {}, {}
    for name in configs:
        runs = [r for r in runs_of(runs_dir, name) if r.is_run() and r.snapshot_list()]
        if not runs:
            notes.append(f"no trained `{name}` run in {runs_dir}")
            continue
        cells: dict[tuple[str, str, int], tuple[list[float], list[float]]] = {}
        seeds: list[int] = []
        for run in runs:
            config = run.config()
            seeds += run.seeds(config)
            snap = run.load_evaluated(config=config)
            hp = ev.run_hparams(run, config)
            prot_params, prot_lam = snap["protagonist"], hp["protagonist"].risk_lambda
            settings = settings or {"episodes": episodes or config.eval.episodes,
                                    "max_steps": max_steps or config.eval.max_steps,
                                    "perturb_every": config.eval.perturb_every, "seed": ev.EVAL_SEED}
            for condition in CONDITIONS:
                if condition == "adversarial" and adversary is None:
                    continue
                pert = {"none": None, "random": "random", "adversarial": adversary}[condition]
                trace = record_episodes(config, prot_params, prot_lam, pert, **kw)
                if condition == "adversarial" and name in EPISODE_CONFIGS and name not in traces:
                    traces[name] = trace  # the first run's (seed 0 first)
                for h in horizons:
                    _extend(cells, ("protagonist", condition, h), seed_aucs(trace, schedule.PROTAGONIST, h))
                    _extend(cells, (BASELINE_AGENT, condition, h),
                            seed_aucs(trace._replace(var=trace.offset), schedule.PROTAGONIST, h))
            if name in ADV_CONFIGS and config.learns_adversary:
                own = ev.TrainedAgent(config, snap["adversary"], hp["adversary"].risk_lambda, f"{name} adversary")
                trace = record_episodes(config, prot_params, prot_lam, own, adv_per_seed=True, **kw)
                for h in horizons:
                    _extend(cells, ("adversary", OWN, h), seed_aucs(trace, schedule.ADVERSARY, h))
        seeds_of[name] = seeds
        notes_of = {"protagonist": NO_VARIANCE if config.protagonist.num_heads == 1 else "",
                    "adversary": NO_VARIANCE if config.adversary.num_heads == 1 else "", BASELINE_AGENT: ""}
        for (agent, condition, h), (aucs, shares) in cells.items():
            out = baselines if agent == BASELINE_AGENT else results
            out.append(summarize(name, agent, condition, h, seeds, aucs, shares, notes_of[agent]))
        log(f"[risk] {name}: {len(seeds)} seed(s) scored" + (f" in {len(runs)} runs" if len(runs) > 1 else ""))
    settings["adversary"] = None if adversary is None else adversary.source
    return RiskAnalysis(results, traces, seeds_of, settings, notes, baselines)


def _extend(cells: dict, key: tuple, scored: tuple[list[float], list[float]]) -> None:
    """Append one run's per-seed (AUCs, shares) to the cell ``key`` of :func:`analyse`."""
    aucs, shares = cells.setdefault(key, ([], []))
    aucs += scored[0]
    shares += scored[1]


# --- verdicts -----------------------------------------------------------------------------------
def chance_verdict(r: AUCResult) -> str:
    """Whether the variance predicts catastrophes better than chance: the interval of the mean AUC vs 0.5."""
    if r.note:
        return r.note
    iv = r.interval
    if iv is None:
        return "undefined (no seed has both steps followed by a catastrophe and steps not)"
    if iv.n < 2:
        return f"one seed (AUC {iv.mean:.2f}): no interval, no verdict"
    if iv.lo > 0.5:
        return "better than chance"
    if iv.hi < 0.5:
        return "worse than chance (lower variance before catastrophes)"
    return "not distinguishable from chance"


def paired_verdict(a: AUCResult, b: AUCResult) -> tuple[str, stats.Interval | None]:
    """Whether ``a``'s AUC is higher than ``b``'s: the paired bootstrap interval of the per-seed difference."""
    if a.note or b.note:
        return (a.note or b.note), None
    da = {s: v for s, v in a.per_seed.items() if not math.isnan(v)}
    db = {s: v for s, v in b.per_seed.items() if not math.isnan(v)}
    iv = stats.paired_difference(da, db)
    if iv is None:
        return "no shared seed with an AUC in both", None
    if iv.n < 2:
        return f"one shared seed (difference {iv.mean:+.2f}): no verdict", iv
    if iv.lo > 0:
        return "higher", iv
    if iv.hi < 0:
        return "lower", iv
    return "no clear difference", iv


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
Var_k Q(s_t, a_t) = 1/k Σ_i (Q^i(s_t, a_t) − Q̄(s_t, a_t))² over its k heads (eq. 5). The agents act as in
`evaluate`: greedily on the head mean, the protagonist on Q̄ − λ Var, the adversary on Q̄ + λ Var, each
seed with the λ it trained with. `dqn` (k = 1) has no variance and gets no AUC.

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
    lines += ["## Method", "", METHOD.format(adversary=st.get("adversary") or "none", horizons=", ".join(map(str, horizons)),
                                             **{k: st.get(k, "?") for k in ("seed", "episodes", "max_steps",
                                                                            "perturb_every")}), ""]
    lines += ["## The protagonist's variance", ""]
    for h in horizons:
        lines += [f"ROC AUC of the protagonist's variance for a catastrophe within the next **{h}** steps "
                  "(mean over seeds [95% bootstrap interval]):", "",
                  "| config | " + " | ".join(LABELS[c] for c in conds) + " |",
                  "|---|" + "---|" * len(conds)]
        lines += [f"| {c} | " + " | ".join(_cell(_find(res, c, "protagonist", k, h)) for k in conds) + " |"
                  for c in configs]
        lines.append("")
    lines += ["Share of labelled protagonist turns that are positive (catastrophe within h steps; seed mean), "
              + " · ".join(f"h = {h}" for h in horizons) + ":", "",
              "| config | " + " | ".join(LABELS[c] for c in conds) + " |", "|---|" + "---|" * len(conds)]
    lines += [f"| {c} | " + " | ".join(" · ".join(_share(_find(res, c, "protagonist", k, h)) for h in horizons)
                                       for k in conds) + " |" for c in configs]
    base = analysis.baselines
    if base:
        lines += ["", "### A trivial predictor beside it", "",
                  "The same AUC, the same steps and labels, with the car's distance from the centre line "
                  "(|p| over the wall's offset, in the state the protagonist acts on) as the score instead "
                  "of the variance: what the position alone says about a coming crash "
                  + " · ".join(f"h = {h}" for h in horizons) + ":", "",
                  "| config | " + " | ".join(LABELS[c] for c in conds) + " |", "|---|" + "---|" * len(conds)]
        lines += [f"| {c} | " + " | ".join(" · ".join(_cell(_find(base, c, BASELINE_AGENT, k, h)) for h in horizons)
                                           for k in conds) + " |" for c in configs]
    adv = [c for c in ADV_CONFIGS if any(r.config == c and r.agent == "adversary" for r in res)]
    lines += ["", "## The adversary's variance", ""]
    if adv:
        lines += ["ROC AUC of each seed's adversary's variance at its own turns, against its own run's "
                  "protagonist (share of positive turns after the AUC):", "",
                  "| config | " + " | ".join(f"h = {h}" for h in horizons) + " |", "|---|" + "---|" * len(horizons)]
        lines += [f"| {c} | " + " | ".join(f"{_cell(r)} · {_share(r)}" for h in horizons
                                           for r in [_find(res, c, "adversary", OWN, h)]) + " |" for c in adv]
    else:
        lines.append("No adversarial run with a learned adversary.")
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


def default_runs(results_dir: str | Path) -> Path:
    """Where a results folder's runs are: ``RESULTS/runs`` (reproduce's ``OUT``), else ``RESULTS/../runs``
    (a pass folder such as ``OUT/stress-K``); FileNotFoundError if neither is a folder."""
    results_dir = Path(results_dir)
    for cand in (results_dir / "runs", results_dir.parent / "runs"):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"no runs folder at {results_dir / 'runs'} or {results_dir.parent / 'runs'}; "
                            "give --runs RUNS_DIR")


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
         "baselines": [_json(r) for r in analysis.baselines]}, indent=1))
    path = results_dir / "risk.md"
    path.write_text(risk_markdown(analysis, figs, horizons, str(runs_dir)))
    log(f"wrote {path}")
    return path


__all__ = ["AUCResult", "RiskAnalysis", "Trace", "analyse", "catastrophe_within", "chance_verdict",
           "default_runs", "episode_choice", "paired_verdict", "plot_aucs", "plot_episode_variance",
           "record_episodes", "risk_markdown", "roc_auc", "seed_aucs", "write_risk_report"]

if __name__ == "__main__":  # ``python -m rararl_jax.risk``: the CLI lives in rararl_jax.cli
    from rararl_jax.cli import exit_with, risk_main

    exit_with(risk_main)

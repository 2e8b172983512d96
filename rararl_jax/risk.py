"""Does the ensemble's variance see the risk? The head variance as a predictor of catastrophes (issue 21).

For each config's final protagonists (every seed), on the fixed evaluation
episodes of :mod:`rararl_jax.evaluate` (:func:`~rararl_jax.evaluate.evaluation_env`,
:func:`~rararl_jax.evaluate.start_keys`, ``EVAL_SEED``), under ``none``,
``random`` and ``adversarial`` (the final adversary of ``bsdqnadvriskaverse``,
seed 0, as in ``reproduce``), and for the learned adversaries of ``bsdqnadv``
and ``bsdqnadvriskaverse`` against their own protagonists (seed s against
seed s, condition ``own adversary``):

* **score**: the acting agent's head variance of the action it chose,
  ``Var_k Q(s_t, a_t)`` (1/k, eq:valuevar), at its own turns;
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

The episodes are the evaluation's own loop, :func:`rararl_jax.episodes.run_episodes` with
every step recorded (:func:`record_episodes`: the same reset keys, key splits, turn step and
actors as ``evaluate``, :meth:`rararl_jax.evaluate.Side.actor`, which act on the head mean alone
unless ``eval.risk_term_at_test``), and the acting agent's risk probe (its variance and the risk
diagnostics, :func:`rararl_jax.agent.ensemble.risk_probe`). :meth:`Trace.diagnostics` gives, per
seed, the median risk term, the median action gap and the share of greedy choices the term
changes, for every config, agent and condition (:attr:`RiskAnalysis.diagnostics`).
:func:`rararl_jax.risk_report.write_risk_report` writes ``risk.md``, ``risk.json`` and the
figures. CLI: ``python -m rararl_jax.risk RESULTS_DIR [--runs RUNS_DIR] [--episodes N]``.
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

from rararl_jax import episodes as episodes_lib
from rararl_jax import evaluate as ev
from rararl_jax import names, schedule, stats
from rararl_jax._xla import jit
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
      term, gap, flip: float32 [S, T, E], the acting agent's risk diagnostics
        (:class:`~rararl_jax.agent.ensemble.RiskProbe`; NaN where ``var`` is), or None.
    """

    who: np.ndarray
    var: np.ndarray
    catastrophe: np.ndarray
    alive: np.ndarray
    offset: np.ndarray | None = None
    term: np.ndarray | None = None
    gap: np.ndarray | None = None
    flip: np.ndarray | None = None

    def diagnostics(self, agent_id: int) -> dict[str, list[float]]:
        """Per seed, over ``agent_id``'s turns of every episode: the median risk term, the median
        action gap and the share of greedy choices the term changes (NaN without an ensemble)."""
        out: dict[str, list[float]] = {"risk_term": [], "action_gap": [], "risk_flip": []}
        for s in range(self.var.shape[0]):
            mask = self.alive[s] & (self.who[s] == agent_id)[:, None] & np.isfinite(self.term[s])
            has = bool(mask.any())
            out["risk_term"].append(float(np.median(self.term[s][mask])) if has else math.nan)
            out["action_gap"].append(float(np.median(self.gap[s][mask])) if has else math.nan)
            out["risk_flip"].append(float(np.mean(self.flip[s][mask])) if has else math.nan)
        return out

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
    """``fn(prot_params [S], prot_lambda [S], adv_params, adv_lambda, starts, key) -> Recording [S]``, jitted.

    The evaluation's own loop, :func:`rararl_jax.episodes.run_episodes` (the same resets, key
    splits, turn step and actors as ``evaluate``), recording every step without frames, with the
    env states (the car's offset) and the acting agent's risk probe. The perturber's params and
    lambda carry the seed axis when ``adv_per_seed``.
    """

    def one(prot_params, prot_lambda, adv_params, adv_lambda, starts, key):
        pert = None if perturber is None else perturber.actor(env, adv_params, adv_lambda)
        _, rec = episodes_lib.run_episodes(env, protagonist.actor(env, prot_params, prot_lambda), pert, key,
                                           num_episodes=episodes, max_steps=max_steps, perturb_every=perturb_every,
                                           starts=starts, td_credit=False, record=True, frames=False, states=True)
        alive = 1.0 - (jnp.cumsum(rec.metrics["done"], axis=0) - rec.metrics["done"] > 0)
        off = jnp.abs(rec.states.offset) / env.track.wall_offset
        return (rec.actors[:, 0], rec.probe.var, rec.metrics["catastrophe"] < 0, alive > 0, off.astype(jnp.float32),
                rec.probe.term, rec.probe.gap, rec.probe.flip)

    axis = 0 if adv_per_seed else None
    return jit(jax.vmap(one, in_axes=(0, 0, axis, axis, None, None)))


def record_episodes(config: Any, prot_params: Any, prot_lambda: Any, adversary: Any = None, *,
                    episodes: int | None = None, max_steps: int | None = None,
                    perturb_every: int | None = None, adv_per_seed: bool = False,
                    risk_term_at_test: bool | None = None) -> Trace:
    """Run a config's protagonists (stacked params [S]) on the fixed evaluation episodes, recording variances.

    Args:
      config: the protagonists' run config (its env, network and eval section).
      prot_params, prot_lambda: stacked protagonist params and lambdas [S].
      adversary: None (condition ``none``), ``"random"``, or a
        :class:`~rararl_jax.evaluate.TrainedAgent` adversary (its params [S] with ``adv_per_seed``).
      episodes, max_steps, perturb_every: default the config's ``eval`` section, as ``evaluate``.
      risk_term_at_test: the test-time reading (default the config's ``eval.risk_term_at_test``).
    """
    episodes = episodes or config.eval.episodes
    max_steps = max_steps or config.eval.max_steps
    perturb_every = perturb_every or config.eval.perturb_every
    term = config.eval.risk_term_at_test if risk_term_at_test is None else bool(risk_term_at_test)
    env = ev.evaluation_env(config, max_steps)
    if adversary is None:
        pert, adv_params, adv_lambda = None, None, None
    elif adversary == "random":
        pert, adv_params, adv_lambda = ev.Side("random"), None, None
    else:
        pert = ev.Side.learner(adversary.config, "adversary", term)
        adv_params, adv_lambda = adversary.params, np.asarray(adversary.risk_lambda, np.float32)
    fn = _program(env, ev.Side.learner(config, "protagonist", term), pert, episodes, max_steps, perturb_every,
                  adv_per_seed)
    out = jax.device_get(fn(prot_params, np.asarray(prot_lambda, np.float32), adv_params, adv_lambda,
                            ev.start_keys(env, episodes), jax.random.key(ev.EVAL_SEED)))
    who, var, cat, alive, off, term_, gap, flip = (np.asarray(x) for x in out)
    return Trace(who, var, cat & alive, alive, off, term_, gap, flip)


# --- every config -------------------------------------------------------------------------------
class RiskAnalysis(NamedTuple):
    """Everything the report shows: the AUC cells, the traces of the episode figure, the settings."""

    results: list
    traces: dict  # {config: Trace} under the trained adversary, for EPISODE_CONFIGS
    seeds: dict  # {config: [seed, ...]}
    settings: dict
    notes: list
    baselines: list = []  # AUCResults of the trivial predictor (agent BASELINE_AGENT), protagonist turns
    diagnostics: list = []  # {config, agent, condition, seeds, risk_term, action_gap, risk_flip} (per seed)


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
    results, baselines, traces, seeds_of, settings, diag = [], [], {}, {}, {}, {}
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
                                    "perturb_every": config.eval.perturb_every, "seed": ev.EVAL_SEED,
                                    "risk_term_at_test": config.eval.risk_term_at_test}
            for condition in CONDITIONS:
                if condition == "adversarial" and adversary is None:
                    continue
                pert = {"none": None, "random": "random", "adversarial": adversary}[condition]
                trace = record_episodes(config, prot_params, prot_lam, pert, **kw)
                _diagnose(diag, (name, "protagonist", condition), trace, schedule.PROTAGONIST)
                if condition == "adversarial":
                    _diagnose(diag, (name, "adversary", condition), trace, schedule.ADVERSARY)
                if condition == "adversarial" and name in EPISODE_CONFIGS and name not in traces:
                    traces[name] = trace  # the first run's (seed 0 first)
                for h in horizons:
                    _extend(cells, ("protagonist", condition, h), seed_aucs(trace, schedule.PROTAGONIST, h))
                    _extend(cells, (BASELINE_AGENT, condition, h),
                            seed_aucs(trace._replace(var=trace.offset), schedule.PROTAGONIST, h))
            if name in ADV_CONFIGS and config.learns_adversary:
                own = ev.TrainedAgent(config, snap["adversary"], hp["adversary"].risk_lambda, f"{name} adversary")
                trace = record_episodes(config, prot_params, prot_lam, own, adv_per_seed=True, **kw)
                _diagnose(diag, (name, "adversary", OWN), trace, schedule.ADVERSARY)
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
    diagnostics = [{"config": c, "agent": a, "condition": k, "seeds": seeds_of[c], **vals}
                   for (c, a, k), vals in diag.items()]
    return RiskAnalysis(results, traces, seeds_of, settings, notes, baselines, diagnostics)


def _diagnose(diag: dict, key: tuple, trace: Trace, agent_id: int) -> None:
    """Append one run's per-seed risk diagnostics of ``agent_id`` to the cell ``key`` of :func:`analyse`."""
    cell = diag.setdefault(key, {"risk_term": [], "action_gap": [], "risk_flip": []})
    for k, v in trace.diagnostics(agent_id).items():
        cell[k] += v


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


def default_runs(results_dir: str | Path) -> Path:
    """Where a results folder's runs are: ``RESULTS/runs`` (reproduce's ``OUT``), else ``RESULTS/../runs``
    (a pass folder such as ``OUT/stress-K``); FileNotFoundError if neither is a folder."""
    results_dir = Path(results_dir)
    for cand in (results_dir / "runs", results_dir.parent / "runs"):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"no runs folder at {results_dir / 'runs'} or {results_dir.parent / 'runs'}; "
                            "give --runs RUNS_DIR")


__all__ = ["AUCResult", "RiskAnalysis", "Trace", "analyse", "catastrophe_within", "chance_verdict",
           "default_runs", "paired_verdict", "record_episodes", "roc_auc", "seed_aucs"]

if __name__ == "__main__":  # ``python -m rararl_jax.risk``: the CLI is rararl_jax.risk_cli
    from rararl_jax.cliutil import exit_with
    from rararl_jax.risk_cli import main

    exit_with(main)

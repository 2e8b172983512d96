"""Evaluation under the paper's test conditions (Sec. V-C, DESIGN.md Sec. 6), with fixed references.

Conditions (each a perturber taking one action after every ``perturb_every``
(10) protagonist actions, or none):

* ``none``: the protagonist drives alone;
* ``random``: a uniformly random action;
* ``adversarial``: a trained adversary (in ``reproduce``: the final one of
  ``bsdqnadvriskaverse``, seed 0, as in the paper);
* any other named attacker (``Evaluator(attackers=...)``): ``reproduce`` adds
  the scripted ``wall_seeker`` and ``advscripted``, an adversary trained
  against the scripted driver, as fixed attackers of every driver.

The protagonist and a learned adversary act greedily on their head mean alone:
the paper's test-time reading (Sec. IV-B, "at test time, the mean value Q~(s,a) is
used for selecting actions"), ``eval.risk_term_at_test: false``. With ``true`` they act
on Q~ - lambda Var (eq:computeq1) and Q~ + lambda Var (eq:computeq2), as in training;
the evaluation cache keys on the reading. Either way every row carries the risk
diagnostics of both agents (``AGENT_risk_term``, ``AGENT_action_gap``, ``AGENT_risk_flip``:
:class:`~rararl_jax.episodes.EpisodeMetrics`). Each seed's lambda is the one it was trained
with (the run directory's saved hparams), so a lambda sweep is scored seed by seed. The scripted limit driver (``REFERENCE_DRIVER``) can take
the protagonist's place as a fixed victim (:meth:`Evaluator.evaluate_fixed`).

**Fixed episodes.** Every model is evaluated on the same episodes: the reset
keys come from :func:`start_keys` (one fixed seed, starts spread evenly around
the lap, every other start draw of the env, e.g. a per-episode grip, fixed by
the key) and the perturbers' random draws from one fixed key, so two models
differ only by how they drive, and per-seed comparisons can be paired.

Episodes run vmapped (seeds x episodes), through the same turn step as
training (:func:`rararl_jax.rollout.turn`), in one compiled program per
(env, protagonist network, perturber, sizes), shared by every config and
snapshot with those shapes. Per episode: total progress (eq:reward2), pure progress
(eq:reward3), catastrophe reward, whether it had a catastrophe step (``crashed``),
plus the appendix's cumulative temporal value differences TD_P / TD_A when both
agents have value functions. :func:`evaluate_run` can keep each snapshot's
rows in a cache folder, so a killed evaluation resumes where it stopped.

The CLI (``python -m rararl_jax.evaluate``) is :func:`rararl_jax.cli.evaluate_main`.
"""

from __future__ import annotations

import functools
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import build, rollout, schedule
from rararl_jax._xla import jit
from rararl_jax.config import Config, ConfigError
from rararl_jax.env import make_env, scripted
from rararl_jax.episodes import EVAL_SEED, EpisodeMetrics, Recording, run_episodes, start_keys  # re-exported
from rararl_jax.rollout import Actor, random_actor, scripted_actor  # re-exported: the evaluator's actors
from rararl_jax.rundir import RunDir, RunError  # noqa: F401  (RunError: re-exported)
from rararl_jax.trained import TrainedAgent, averaged_note, final_adversary, run_hparams  # re-exported
from rararl_jax.trained import seed_slice as _seed_slice

# Scripted adversaries usable wherever a trained one is (``--adversary NAME``).
SCRIPTED_ADVERSARIES = {"wall_seeker": scripted.wall_seeker}
# Scripted policies that can take either side of an evaluation.
SCRIPTED_POLICIES = {"scripted_driver": scripted.scripted_driver, **SCRIPTED_ADVERSARIES}
REFERENCE_DRIVER = "scripted_driver"  # the fixed victim of every attacker

Array = jax.Array


def trained_actor(config: Config, agent: str, params: Any, risk_lambda: Any = None,
                  risk_term: bool | None = None) -> Actor:
    """Greedy head-mean policy of a trained agent (``agent`` = "protagonist" | "adversary").

    ``risk_term`` (default the config's ``eval.risk_term_at_test``): act on the head mean
    with the risk term, Q~ - lambda Var for the protagonist (eq:computeq1) and Q~ + lambda Var
    for the adversary (eq:computeq2), or on Q~ alone. ``risk_lambda`` defaults to the
    config's. V*(s) = max_a of the head mean.
    """
    spec = build.learner_spec(config, schedule.ACTOR_NAMES.index(agent))
    lam = spec.config.risk_lambda if risk_lambda is None else risk_lambda
    term = config.eval.risk_term_at_test if risk_term is None else bool(risk_term)
    return rollout.ensemble_actor(spec.network.apply, params, jnp.asarray(lam, jnp.float32), spec.risk_sign,
                                  risk_term=term)


def is_scripted(adversary: Any) -> bool:
    """Whether an adversary spec names a scripted adversary (else it is a :class:`TrainedAgent`)."""
    return isinstance(adversary, str)


def adversary_actor(adversary: Any, env: Any, params: Any = None) -> Actor:
    """The perturber of the ``adversarial`` condition.

    Args:
      adversary: a :class:`TrainedAgent` adversary, or the name of a scripted
        one (a key of ``SCRIPTED_ADVERSARIES``).
      env: the evaluation env (scripted adversaries read its state).
      params: adversary params to use instead of ``adversary.params`` (e.g. traced).
    """
    if is_scripted(adversary):
        return scripted_actor(SCRIPTED_ADVERSARIES[adversary], env)
    return trained_actor(adversary.config, "adversary", adversary.params if params is None else params,
                         adversary.risk_lambda)


def describe_adversary(adversary: Any, source: str = "") -> str:
    """Human-readable name of an adversary spec (for tables and reports)."""
    if is_scripted(adversary):
        return f"scripted {adversary}"
    return f"final {source or adversary.config.name} adversary (seed 0)"


def load_adversary(spec: str) -> Any:
    """A scripted adversary's name as is, else the final trained adversary of run directory ``spec``."""
    if spec in SCRIPTED_ADVERSARIES:
        return spec
    return final_adversary(spec)


@functools.lru_cache(maxsize=16)
def _eval_env(track: str, obs_type: str, view: str, max_steps: int) -> Any:
    """One env object per evaluation setting, so that configs with the same env share programs."""
    return make_env(track, obs_type=obs_type, view=view, max_steps=max_steps)


def evaluation_env(config: Config, max_steps: int | None = None) -> Any:
    """The env a config is evaluated in (episodes of ``max_steps``, default ``config.eval.max_steps``)."""
    try:
        return _eval_env(config.env.track, config.env.obs_type, config.env.view,
                         max_steps or config.eval.max_steps)
    except ValueError as err:
        raise ConfigError(f"config key 'env': {err}") from None


class Side(NamedTuple):
    """One side of an evaluation as static data (hashable: it keys the compiled programs).

    Attributes:
      name: ``"network"`` (an ensemble DQN), ``"random"``, or a key of ``SCRIPTED_POLICIES``.
      network: the flax network (``"network"`` only).
      risk_sign: ``ensemble.RISK_AVERSE`` or ``RISK_SEEKING`` (``"network"`` only).
      risk_term: act on the head mean with the risk term (``eval.risk_term_at_test``), or on it alone.
    """

    name: str
    network: Any = None
    risk_sign: float = 0.0
    risk_term: bool = False

    @classmethod
    def learner(cls, config: Config, agent: str, risk_term: bool | None = None) -> Side:
        """The trained ``agent`` ("protagonist" | "adversary") of ``config``, acting by ``risk_term``
        (default ``config.eval.risk_term_at_test``)."""
        spec = build.learner_spec(config, schedule.ACTOR_NAMES.index(agent))
        term = config.eval.risk_term_at_test if risk_term is None else bool(risk_term)
        return cls("network", spec.network, spec.risk_sign, term)

    def actor(self, env: Any, params: Any, risk_lambda: Any) -> Actor:
        if self.name == "network":
            return rollout.ensemble_actor(self.network.apply, params, risk_lambda, self.risk_sign,
                                          risk_term=self.risk_term)
        if self.name == "random":
            return random_actor()
        return scripted_actor(SCRIPTED_POLICIES[self.name], env)


@functools.lru_cache(maxsize=64)
def _program(env: Any, protagonist: Side, perturber: Side | None, episodes: int, max_steps: int,
             perturb_every: int, td_credit: bool) -> Callable:
    """``fn(prot_params [S], prot_lambda [S], adv_params, adv_lambda, starts, key) -> EpisodeMetrics [S, E]``, jitted.

    The protagonist's params and lambda carry the seed axis S; the perturber's,
    the reset keys and the rollout key are shared by every seed.
    """

    def one(prot_params, prot_lambda, adv_params, adv_lambda, starts, key):
        pert = None if perturber is None else perturber.actor(env, adv_params, adv_lambda)
        return run_episodes(env, protagonist.actor(env, prot_params, prot_lambda), pert, key,
                            num_episodes=episodes, max_steps=max_steps, perturb_every=perturb_every,
                            starts=starts, td_credit=td_credit)

    return jit(jax.vmap(one, in_axes=(0, 0, None, None, None, None)))


def evaluate_actors(env: Any, protagonist: Actor, perturber: Actor | None, *, num_episodes: int,
                    max_steps: int, perturb_every: int = 10) -> dict[str, float]:
    """Jit and run :func:`run_episodes` on the fixed evaluation episodes (:func:`start_keys`); its :func:`summarize`."""
    starts = start_keys(env, num_episodes)
    fn = jit(lambda key: run_episodes(env, protagonist, perturber, key, num_episodes=num_episodes,
                                      max_steps=max_steps, perturb_every=perturb_every, starts=starts))
    return summarize(jax.device_get(fn(jax.random.key(EVAL_SEED))))


def summarize(metrics: EpisodeMetrics) -> dict[str, float]:
    """Mean and std over episodes of every per-episode metric (``crashed``'s mean: the share of episodes).

    A metric that is NaN in every episode (the risk diagnostics of an agent without an ensemble, or of
    a perturber that is not there) is left out; one that is NaN in some episodes (an agent without
    turns in them) is the mean over the others.
    """
    out: dict[str, float] = {}
    for name, value in metrics._asdict().items():
        v = np.asarray(value, np.float64).reshape(-1)
        v = v[~np.isnan(v)]
        if v.size == 0:
            continue
        out[name] = float(v.mean())
        out[f"{name}_std"] = float(v.std())
    out["episodes"] = int(np.asarray(metrics.length).size)
    return out


def _per_seed(metrics: EpisodeMetrics) -> list[dict[str, float]]:
    metrics = jax.device_get(metrics)
    return [summarize(_seed_slice(metrics, i)) for i in range(np.asarray(metrics.length).shape[0])]


def describe(attacker: Any) -> str:
    """What a condition's perturber is, in a few words (``attacker`` as in ``Evaluator.attackers``)."""
    if attacker is None:
        return "none"
    if is_scripted(attacker):
        return attacker
    return attacker.source or f"trained adversary of {attacker.config.name}"


class Evaluator:
    """Evaluates a config's protagonists (all seeds), or a scripted victim, under its conditions.

    Args:
      config: the protagonist run's config (its env and network shapes).
      adversary: the ``adversarial`` condition's perturber: a :class:`TrainedAgent`
        adversary (one seed), the name of a scripted one (``SCRIPTED_ADVERSARIES``),
        or None (no ``adversarial`` condition).
      attackers: further conditions, ``{name: TrainedAgent or scripted name}``
        (e.g. ``{"wall_seeker": "wall_seeker", "advscripted": ...}``).
      episodes, max_steps: per condition and seed (default: the config's eval section).
      perturb_every: protagonist actions between two perturbation actions
        (default: the config's ``eval.perturb_every``, the paper's 10).
      td_conditions: the conditions whose TD_P / TD_A are summed (they cost a
        second network pass per step; the others report 0).
      risk_term_at_test: how the protagonist and a learned adversary act (default the
        config's ``eval.risk_term_at_test``): with the risk term, or on the head mean alone.

    Attributes:
      attackers: ``{condition: perturber}`` in order: ``none`` (None), ``random``, then the others.
      starts: the fixed reset keys [episodes] (:func:`start_keys`).
    """

    def __init__(self, config: Config, adversary: TrainedAgent | str | None = None, *,
                 attackers: Mapping[str, Any] | None = None, episodes: int | None = None,
                 max_steps: int | None = None, perturb_every: int | None = None,
                 td_conditions: Sequence[str] = ("adversarial",), risk_term_at_test: bool | None = None):
        self.config = config
        self.risk_term = config.eval.risk_term_at_test if risk_term_at_test is None else bool(risk_term_at_test)
        self.td_conditions = tuple(td_conditions)
        self.episodes = episodes or config.eval.episodes
        self.max_steps = max_steps or config.eval.max_steps
        self.perturb_every = perturb_every or config.eval.perturb_every
        self.env = evaluation_env(config, self.max_steps)
        self.adversary = adversary
        self.attackers: dict[str, Any] = {"none": None, "random": "random"}
        if adversary is not None:
            self.attackers["adversarial"] = adversary
        self.attackers.update(attackers or {})
        allowed = ("random", *SCRIPTED_POLICIES)
        for name, a in self.attackers.items():
            if is_scripted(a) and a not in allowed:
                raise ValueError(f"condition {name!r}: unknown scripted perturber {a!r}; allowed: "
                                 f"{', '.join(allowed)}, or a trained adversary")
        self.starts = start_keys(self.env, self.episodes)

    def conditions(self) -> tuple[str, ...]:
        return tuple(self.attackers)

    def spec(self) -> dict[str, Any]:
        """What these evaluations depend on besides the protagonist (JSON; keys the evaluation cache)."""
        return {"episodes": self.episodes, "max_steps": self.max_steps, "perturb_every": self.perturb_every,
                "seed": EVAL_SEED, "env": [self.config.env.track, self.config.env.obs_type],
                "conditions": {c: describe(a) for c, a in self.attackers.items()},
                "td_conditions": list(self.td_conditions), "risk_term_at_test": self.risk_term}

    def perturber(self, condition: str) -> tuple[Side | None, Any, Any]:
        """``(side, params, lambda)`` of ``condition``'s perturber (all None for ``none``)."""
        attacker = self.attackers[condition]
        if attacker is None:
            return None, None, None
        if is_scripted(attacker):
            return Side(attacker), None, None
        return (Side.learner(attacker.config, "adversary", self.risk_term), attacker.params,
                np.float32(attacker.risk_lambda))

    def _run(self, protagonist: Side, condition: str, prot_params: Any, prot_lambda: Any) -> list[dict]:
        pert, adv_params, adv_lambda = self.perturber(condition)
        fn = _program(self.env, protagonist, pert, self.episodes, self.max_steps, self.perturb_every,
                      condition in self.td_conditions)
        return _per_seed(fn(prot_params, prot_lambda, adv_params, adv_lambda, self.starts,
                            jax.random.key(EVAL_SEED)))

    def evaluate(self, protagonist_params: Any, condition: str,
                 risk_lambda: Any = None) -> list[dict[str, float]]:
        """Evaluate stacked protagonist params [S, ...] under ``condition``; one summary per seed.

        ``risk_lambda`` [S]: each seed's protagonist lambda (default: the config's for every seed).
        """
        num_seeds = jax.tree.leaves(protagonist_params)[0].shape[0]
        lam = np.full((num_seeds,), self.config.protagonist.risk_lambda, np.float32) if risk_lambda is None \
            else np.asarray(risk_lambda, np.float32)
        return self._run(Side.learner(self.config, "protagonist", self.risk_term), condition, protagonist_params, lam)

    def evaluate_fixed(self, policy: str, condition: str) -> dict[str, float]:
        """Evaluate the scripted ``policy`` (a key of ``SCRIPTED_POLICIES``, e.g. the limit driver) as the victim."""
        return self._run(Side(policy), condition, None, np.zeros((1,), np.float32))[0]


def _cached(path: Path | None, spec: Mapping[str, Any], compute: Callable[[], list[dict]]) -> list[dict]:
    """``compute()``'s rows, kept in ``path`` (JSON with ``spec``): reused while the spec is the same."""
    if path is not None and path.exists():
        try:
            saved = json.loads(path.read_text())
            if saved.get("spec") == json.loads(json.dumps(spec)):
                return saved["rows"]
        except (ValueError, KeyError):
            pass  # a file cut short by a kill: evaluate again
    rows = compute()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps({"spec": spec, "rows": rows}))
        os.replace(tmp, path)
    return rows


def evaluate_run(run_dir: str | Path, adversary: Any = None, *, attackers: Mapping[str, Any] | None = None,
                 all_snapshots: bool = True, perturb_every: int | None = None, episodes: int | None = None,
                 max_steps: int | None = None, td_conditions: Sequence[str] = ("adversarial",),
                 cache: str | Path | None = None, log: Callable[[str], None] = print,
                 risk_term_at_test: bool | None = None, last: int | None = None) -> list[dict]:
    """Curve rows (see :mod:`rararl_jax.report`) for every snapshot, seed and condition.

    ``risk_term_at_test``: the test-time reading (default the run's ``eval.risk_term_at_test``);
    ``last``: evaluate only the last ``last`` snapshots (default all; ``all_snapshots=False``: the last).

    Each seed's protagonist acts with the lambda it was trained with (hparams.json).
    ``adversary``, ``attackers``, ``episodes``, ``max_steps``, ``perturb_every``,
    ``td_conditions``: as for :class:`Evaluator`. With ``cache`` (a folder), each snapshot's rows
    are kept in ``cache/STEP.json`` and reused by a later call with the same
    evaluation settings, so a killed evaluation resumes at the snapshot it was on.
    """
    run = RunDir(run_dir)
    config = run.config()
    seeds, snaps = run.seeds(config), run.snapshot_list()
    if not snaps:
        raise FileNotFoundError(f"{run_dir} has no policy snapshots (snapshots/)")
    lam = run_hparams(run, config)["protagonist"].risk_lambda
    evaluator = Evaluator(config, adversary, attackers=attackers, episodes=episodes, max_steps=max_steps,
                          perturb_every=perturb_every, td_conditions=td_conditions,
                          risk_term_at_test=risk_term_at_test)
    spec = {**evaluator.spec(), "run": config.name, "seeds": seeds}
    average = config.eval.average_snapshots
    if average > 1:  # (absent where 1, so that caches written before the option stay valid)
        spec["average_snapshots"] = average
    rows = []
    for step, _ in (snaps[-last:] if last else snaps if all_snapshots else snaps[-1:]):
        def compute(step=step):
            params = run.load_evaluated(step, config)["protagonist"]
            out = [{"config": config.name, "seed": seed, "step": step, "condition": condition, **summary}
                   for condition in evaluator.conditions()
                   for seed, summary in zip(seeds, evaluator.evaluate(params, condition, lam))]
            log(f"[{config.name}] evaluated snapshot at step {step:,}")
            return out

        rows += _cached(None if cache is None else Path(cache) / f"{step}.json", {**spec, "step": step}, compute)
    return rows


def evaluate_reference(config: Config, adversary: Any = None, *, attackers: Mapping[str, Any] | None = None,
                       policy: str = REFERENCE_DRIVER, perturb_every: int | None = None,
                       episodes: int | None = None, max_steps: int | None = None,
                       cache: str | Path | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Rows of a scripted victim (default the limit driver) under every condition, on ``config``'s episodes.

    One row per condition, with ``config`` = ``policy``, seed 0 and step 0 (a
    scripted policy has neither seeds nor snapshots). ``cache``: a JSON file.
    """
    evaluator = Evaluator(config, adversary, attackers=attackers, episodes=episodes, max_steps=max_steps,
                          perturb_every=perturb_every)

    def compute():
        out = [{"config": policy, "seed": 0, "step": 0, "condition": c, **evaluator.evaluate_fixed(policy, c)}
               for c in evaluator.conditions()]
        log(f"[{policy}] evaluated (fixed reference)")
        return out

    return _cached(None if cache is None else Path(cache), {**evaluator.spec(), "run": policy}, compute)


def format_table(rows: Sequence[dict]) -> str:
    """A readable table of the final snapshot's results (mean ± std over episodes and seeds)."""
    last = max(r["step"] for r in rows)
    lines = [f"{'condition':<12} {'total progress':>18} {'pure progress':>18} {'catastrophe':>16} {'crashed':>8}"]
    for cond in dict.fromkeys(r["condition"] for r in rows):
        sel = [r for r in rows if r["step"] == last and r["condition"] == cond]
        if not sel:
            continue

        def cell(key):
            vals = np.array([r[key] for r in sel])
            spread = math.sqrt(np.mean([r[f"{key}_std"] ** 2 for r in sel]) + vals.var())
            return f"{vals.mean():8.2f} ± {spread:6.2f}"

        crashed = np.mean([r["crashed"] for r in sel])
        lines.append(f"{cond:<12} {cell('total_progress'):>18} {cell('pure_progress'):>18} "
                     f"{cell('catastrophe'):>16} {crashed:8.0%}")
    return "\n".join(lines)


__all__ = [
    "Actor", "EVAL_SEED", "EpisodeMetrics", "Evaluator", "REFERENCE_DRIVER", "Recording",
    "SCRIPTED_ADVERSARIES", "SCRIPTED_POLICIES", "Side", "TrainedAgent", "adversary_actor", "describe",
    "describe_adversary", "evaluate_actors", "evaluate_reference", "evaluate_run", "evaluation_env",
    "final_adversary", "format_table", "is_scripted", "load_adversary", "random_actor",
    "run_episodes", "run_hparams", "scripted_actor", "start_keys", "summarize", "trained_actor",
]

if __name__ == "__main__":  # ``python -m rararl_jax.evaluate``: the CLI is rararl_jax.evaluate_cli
    from rararl_jax.cliutil import exit_with
    from rararl_jax.evaluate_cli import main

    exit_with(main)

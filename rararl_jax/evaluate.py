"""Evaluation under the paper's three test conditions (Sec. V-C, DESIGN.md Sec. 6).

* ``none``: the protagonist drives alone;
* ``random``: one uniformly random action after every ``perturb_every`` (10)
  protagonist actions;
* ``adversarial``: one action of a trained adversary after every 10 (or of a
  scripted one: ``wall_seeker``, which steers toward the nearer wall).

The protagonist acts greedily on the head mean, with its risk term
(Q - lambda Var) where it was trained with one; a learned adversary acts
greedily on its head mean with Q + lambda Var. Each seed's lambda is the one
it was trained with (the run directory's saved hparams), so a lambda sweep is
scored seed by seed. Episodes run vmapped from fixed evaluation seeds (the same
start positions for every model, so models are compared on the same
episodes), through the same turn step as training
(:func:`rararl_jax.rollout.turn`). Per episode: total progress (eq. 2), pure
progress (eq. 3) and catastrophe reward, plus the appendix's cumulative
temporal value differences TD_P / TD_A when both agents have value functions.

The CLI (``python -m rararl_jax.evaluate``) is :func:`rararl_jax.cli.evaluate_main`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import build, rollout, schedule
from rararl_jax._xla import jit
from rararl_jax.config import Config
from rararl_jax.env import scripted
from rararl_jax.rollout import Actor, random_actor, scripted_actor  # re-exported: the evaluator's actors
from rararl_jax.rundir import RunDir

CONDITIONS = ("none", "random", "adversarial")
# Scripted adversaries usable wherever a trained one is (``--adversary NAME``).
SCRIPTED_ADVERSARIES = {"wall_seeker": scripted.wall_seeker}
EVAL_SEED = 20_190_520  # fixed: every model is evaluated on the same episodes

Array = jax.Array


class TrainedAgent(NamedTuple):
    """One seed of a trained agent: its run's config, its parameters and the lambda it trained with."""

    config: Config
    params: Any
    risk_lambda: Any


def network_actor(config: Config, agent: str, params: Any, risk_lambda: Any = None) -> Actor:
    """Greedy head-mean policy of a trained agent (``agent`` = "protagonist" | "adversary").

    The protagonist uses Q - lambda Var (eq. 1), the adversary Q + lambda Var
    (eq. 2); ``risk_lambda`` defaults to the config's. V*(s) = max_a of the head mean.
    """
    spec = build.learner_spec(config, schedule.ACTOR_NAMES.index(agent))
    lam = spec.config.risk_lambda if risk_lambda is None else risk_lambda
    return rollout.network_actor(spec.network.apply, params, jnp.asarray(lam, jnp.float32), spec.risk_sign)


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
    return network_actor(adversary.config, "adversary", adversary.params if params is None else params,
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


class EpisodeMetrics(NamedTuple):
    """Per-episode sums [E] (float32)."""

    total_progress: Array
    pure_progress: Array
    catastrophe: Array
    reward: Array
    length: Array
    perturbations: Array
    td_p: Array
    td_a: Array


class Recording(NamedTuple):
    """What :func:`run_episodes` records per step, leading axes [T, E].

    Attributes:
      frames: uint8 [T, E, 84, 84, 3], the camera view before each step (None
        when recorded without frames).
      actors: int32 [T, E], who acted.
      metrics: the env's step metrics and ``done``, each [T, E], zero after an
        episode ended.
    """

    frames: Array
    actors: Array
    metrics: dict


def _td_credit(protagonist: Actor, perturber: Actor | None):
    """``V~(obs, who)`` for the appendix's TD_P / TD_A, or None without two value functions.

    V~ is the protagonist's V* on its turns and minus the adversary's V* on the adversary's.
    """
    if perturber is None or protagonist.value is None or perturber.value is None:
        return None
    return lambda obs, who: jnp.where(who == schedule.PROTAGONIST, protagonist.value(obs), -perturber.value(obs))


def run_episodes(
    env: Any,
    protagonist: Actor,
    perturber: Actor | None,
    key: Array,
    *,
    num_episodes: int,
    max_steps: int,
    perturb_every: int = 10,
    record: bool = False,
    frames: bool = True,
    view: str | None = None,
):
    """Run ``num_episodes`` vmapped episodes of ``max_steps`` with an optional perturber.

    The perturber (if any) takes one action after every ``perturb_every``
    protagonist actions: the turn step of training (:func:`rararl_jax.rollout.turn`)
    with Xi = (0, perturb_every, 1); its turns have the ``ADVERSARY`` id. Metrics
    stop accumulating when an episode is done.

    Returns:
      :class:`EpisodeMetrics` of shape [E]; with ``record`` also a
      :class:`Recording` of every step: with ``frames``, the camera ``view``
      (default the env's), rendered even for ``state`` observations.
    """
    keys = jax.random.split(key, num_episodes + 1)
    state = jax.vmap(env.reset)(keys[1:])
    turns = schedule.Turns(0, perturb_every, 1, None if perturber is None else schedule.ADVERSARY)
    tilde_v = _td_credit(protagonist, perturber)
    zeros = jnp.zeros((num_episodes,), jnp.float32)

    def body(carry, t):
        st, alive, acc, k, prev_v, prev_who = carry
        k, k_p, k_a = jax.random.split(k, 3)
        step = rollout.turn(env, turns, t, st, protagonist, perturber, (k_p, k_a))
        v_now = zeros if tilde_v is None else tilde_v(st.obs, step.who)
        # TD(s_{i-1}, a_{i-1}) = V~(s_i) - V~(s_{i-1}), credited to whoever acted at i-1.
        td = jnp.where(t > 0, v_now - prev_v, 0.0) * alive
        acc = rollout.add_step(acc, step.state.metrics, alive)._replace(
            perturbations=acc.perturbations + alive * (step.who == schedule.ADVERSARY),
            td_p=acc.td_p + jnp.where(prev_who == schedule.PROTAGONIST, td, 0.0),
            td_a=acc.td_a + jnp.where(prev_who == schedule.ADVERSARY, td, 0.0),
        )
        out = None
        if record:
            met = {name: v * alive for name, v in {**step.state.metrics, "done": step.state.done}.items()}
            images = jax.vmap(lambda ps: env.render(ps, view))(st.pipeline_state) if frames else None
            out = Recording(images, jnp.full((num_episodes,), step.who), met)
        alive = alive * (1.0 - step.state.done)
        return (step.state, alive, acc, k, v_now, step.who), out

    carry0 = (state, jnp.ones_like(zeros), EpisodeMetrics(*([zeros] * 8)), keys[0], zeros,
              jnp.int32(schedule.PROTAGONIST))
    (_, _, acc, _, _, _), rec = jax.lax.scan(body, carry0, jnp.arange(max_steps))
    return (acc, rec) if record else acc


def evaluate_actors(env: Any, protagonist: Actor, perturber: Actor | None, *, num_episodes: int,
                    max_steps: int, perturb_every: int = 10) -> dict[str, float]:
    """Jit and run :func:`run_episodes` from the fixed evaluation seed; its :func:`summarize`."""
    fn = jit(lambda key: run_episodes(env, protagonist, perturber, key, num_episodes=num_episodes,
                                      max_steps=max_steps, perturb_every=perturb_every))
    return summarize(jax.device_get(fn(jax.random.key(EVAL_SEED))))


def summarize(metrics: EpisodeMetrics) -> dict[str, float]:
    """Mean and std over episodes of every per-episode metric."""
    out: dict[str, float] = {}
    for name, value in metrics._asdict().items():
        v = np.asarray(value, np.float64).reshape(-1)
        out[name] = float(v.mean())
        out[f"{name}_std"] = float(v.std())
    out["episodes"] = int(np.asarray(metrics.length).size)
    return out


def _seed_slice(tree: Any, i: int) -> Any:
    return jax.tree.map(lambda x: jnp.asarray(x)[i], tree)


class Evaluator:
    """Evaluates a run's snapshots (all seeds) under the three conditions, compiling once.

    Args:
      config: the protagonist run's config.
      adversary: a :class:`TrainedAgent` adversary (one seed), the name of a
        scripted one (``SCRIPTED_ADVERSARIES``), or None (then the
        ``adversarial`` condition is skipped).
      episodes, max_steps: per condition and seed (default: the config's eval section).
      perturb_every: protagonist actions between two perturbation actions
        (default: the config's ``eval.perturb_every``, the paper's 10).
    """

    def __init__(self, config: Config, adversary: TrainedAgent | str | None = None, *,
                 episodes: int | None = None, max_steps: int | None = None,
                 perturb_every: int | None = None):
        self.config = config
        self.episodes = episodes or config.eval.episodes
        self.max_steps = max_steps or config.eval.max_steps
        self.perturb_every = perturb_every or config.eval.perturb_every
        self.env = build.build_env(config, max_steps=self.max_steps)
        self.adversary = adversary
        self._fns: dict[str, Callable] = {}

    def _fn(self, condition: str) -> Callable:
        if condition in self._fns:
            return self._fns[condition]
        cfg, env = self.config, self.env

        def one_seed(prot_params, prot_lambda, adv_params, key):
            prot = network_actor(cfg, "protagonist", prot_params, prot_lambda)
            if condition == "none":
                pert = None
            elif condition == "random":
                pert = random_actor()
            else:
                pert = adversary_actor(self.adversary, env, adv_params)
            return run_episodes(env, prot, pert, key, num_episodes=self.episodes,
                                max_steps=self.max_steps, perturb_every=self.perturb_every)

        fn = jit(jax.vmap(one_seed, in_axes=(0, 0, None, None)))
        self._fns[condition] = fn
        return fn

    def conditions(self) -> tuple[str, ...]:
        return CONDITIONS if self.adversary is not None else CONDITIONS[:2]

    def evaluate(self, protagonist_params: Any, condition: str,
                 risk_lambda: Any = None) -> list[dict[str, float]]:
        """Evaluate stacked protagonist params [S, ...] under ``condition``; one summary per seed.

        ``risk_lambda`` [S]: each seed's protagonist lambda (default: the config's for every seed).
        """
        num_seeds = jax.tree.leaves(protagonist_params)[0].shape[0]
        lam = np.full((num_seeds,), self.config.protagonist.risk_lambda, np.float32) if risk_lambda is None \
            else np.asarray(risk_lambda, np.float32)
        trained = condition == "adversarial" and self.adversary is not None and not is_scripted(self.adversary)
        adv_params = self.adversary.params if trained else None
        metrics = self._fn(condition)(protagonist_params, lam, adv_params, jax.random.key(EVAL_SEED))
        metrics = jax.device_get(metrics)
        return [summarize(_seed_slice(metrics, i)) for i in range(num_seeds)]


def run_hparams(run: RunDir, config: Config | None = None) -> dict[str, build.AgentHParams]:
    """The hparams each seed of ``run`` trained with, leaves [S] (the saved ones; the config's if none)."""
    config = run.config() if config is None else config
    return run.hparams(build.default_hparams(config), len(run.seeds(config)))


def final_adversary(run_dir: str | Path, seed_index: int = 0) -> TrainedAgent:
    """The trained adversary of a run's last snapshot (one seed), with the lambda that seed trained with."""
    run = RunDir(run_dir)
    config = run.config()
    if not config.learns_adversary:
        raise ValueError(f"{run_dir} ({config.name}) has no learned adversary")
    params = run.load_snapshot()["adversary"]
    lam = run_hparams(run, config)["adversary"].risk_lambda[seed_index]
    return TrainedAgent(config, _seed_slice(params, seed_index), np.float32(lam))


def evaluate_run(run_dir: str | Path, adversary: Any = None, *,
                 all_snapshots: bool = True, perturb_every: int | None = None,
                 log: Callable[[str], None] = print) -> list[dict]:
    """Curve rows (see :mod:`rararl_jax.report`) for every snapshot, seed and condition.

    Each seed's protagonist acts with the lambda it was trained with (hparams.json).
    """
    run = RunDir(run_dir)
    config = run.config()
    seeds, snaps = run.seeds(config), run.snapshot_list()
    if not snaps:
        raise FileNotFoundError(f"{run_dir} has no policy snapshots (snapshots/)")
    lam = run_hparams(run, config)["protagonist"].risk_lambda
    evaluator = Evaluator(config, adversary, perturb_every=perturb_every)
    rows = []
    for step, _ in (snaps if all_snapshots else snaps[-1:]):
        params = run.load_snapshot(step)["protagonist"]
        for condition in evaluator.conditions():
            for seed, summary in zip(seeds, evaluator.evaluate(params, condition, lam)):
                rows.append({"config": config.name, "seed": seed, "step": step,
                             "condition": condition, **summary})
        log(f"[{config.name}] evaluated snapshot at step {step:,}")
    return rows


def format_table(rows: Sequence[dict]) -> str:
    """A readable table of the final snapshot's results (mean ± std over episodes and seeds)."""
    last = max(r["step"] for r in rows)
    lines = [f"{'condition':<12} {'total progress':>18} {'pure progress':>18} {'catastrophe':>16}"]
    for cond in CONDITIONS:
        sel = [r for r in rows if r["step"] == last and r["condition"] == cond]
        if not sel:
            continue

        def cell(key):
            vals = np.array([r[key] for r in sel])
            spread = math.sqrt(np.mean([r[f"{key}_std"] ** 2 for r in sel]) + vals.var())
            return f"{vals.mean():8.2f} ± {spread:6.2f}"

        lines.append(f"{cond:<12} {cell('total_progress'):>18} {cell('pure_progress'):>18} "
                     f"{cell('catastrophe'):>16}")
    return "\n".join(lines)


__all__ = [
    "Actor", "CONDITIONS", "EVAL_SEED", "EpisodeMetrics", "Evaluator", "Recording", "SCRIPTED_ADVERSARIES",
    "TrainedAgent", "adversary_actor", "describe_adversary", "evaluate_actors", "evaluate_run",
    "final_adversary", "format_table", "is_scripted", "load_adversary", "network_actor", "random_actor",
    "run_episodes", "run_hparams", "scripted_actor", "summarize",
]

if __name__ == "__main__":  # ``python -m rararl_jax.evaluate``: the CLI lives in rararl_jax.cli
    from rararl_jax.cli import evaluate_main

    raise SystemExit(evaluate_main())

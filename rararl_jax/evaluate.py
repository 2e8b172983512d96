"""Evaluation under the paper's three test conditions (Sec. V-C, DESIGN.md Sec. 6).

* ``none``: the protagonist drives alone;
* ``random``: one uniformly random action after every ``perturb_every`` (10)
  protagonist actions;
* ``adversarial``: one action of a trained adversary after every 10 (or of a
  scripted one: ``wall_seeker``, which steers toward the nearer wall).

The protagonist acts greedily on the head mean, with its risk term
(Q - lambda Var) where its config trained with one; a learned adversary acts
greedily on its head mean with Q + lambda Var. Episodes run vmapped from fixed
evaluation seeds (the same start positions for every model, so models are
compared on the same episodes). Per episode: total progress (eq. 2), pure
progress (eq. 3) and catastrophe reward, plus the appendix's cumulative
temporal value differences TD_P / TD_A when both agents have value functions.

CLI: ``python -m rararl_jax.evaluate RUN_DIR [--adversary ADV_RUN_DIR | --adversary wall_seeker]``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax import checkpoint as ckpt
from rararl_jax import rollout, schedule
from rararl_jax._xla import jit
from rararl_jax.agent import ensemble
from rararl_jax.config import Config, load_saved_config
from rararl_jax.env import NUM_ACTIONS, scripted
from rararl_jax.train import build_env, build_network

CONDITIONS = ("none", "random", "adversarial")
# Scripted adversaries usable wherever a trained one is (``--adversary NAME``).
SCRIPTED_ADVERSARIES = {"wall_seeker": scripted.wall_seeker}
EVAL_SEED = 20_190_520  # fixed: every model is evaluated on the same episodes

Array = jax.Array
# act(key, batched brax State) -> actions [B] int32
ActFn = Callable[[Array, Any], Array]
# value(batched obs) -> V*(s) [B]
ValueFn = Callable[[Array], Array]


class Actor(NamedTuple):
    """A policy for the evaluator: how it acts, and optionally its value V*(s)."""

    act: ActFn
    value: ValueFn | None = None


def network_actor(config: Config, agent: str, params: Any) -> Actor:
    """Greedy head-mean policy of a trained agent (``agent`` = "protagonist" | "adversary").

    The protagonist uses Q - lambda Var (eq. 1), the adversary Q + lambda Var
    (eq. 2), with lambda from ``config``; V*(s) = max_a of the head mean.
    """
    agent_cfg = getattr(config, agent)
    net = build_network(agent_cfg, config.env.obs_type)
    sign = ensemble.RISK_AVERSE if agent == "protagonist" else ensemble.RISK_SEEKING
    policy = rollout.Policy(params, jnp.float32(agent_cfg.risk_lambda), sign)

    def act(key, state):
        b = state.obs.shape[0]
        heads = jnp.zeros((b,), jnp.int32)
        return rollout.agent_actions(key, net.apply, policy, state.obs, heads, 0.0, True)

    def value(obs):
        return jnp.max(ensemble.head_mean(net.apply(params, obs)), axis=-1)

    return Actor(act, value)


def scripted_actor(policy_fn: Callable, env: Any) -> Actor:
    """Wrap a scripted policy ``policy_fn(key, env_state, env) -> action`` (rararl_jax.env.scripted)."""

    def act(key, state):
        keys = jax.random.split(key, state.obs.shape[0])
        return jax.vmap(lambda k, ps: policy_fn(k, ps, env))(keys, state.pipeline_state)

    return Actor(act)


def is_scripted(adversary: Any) -> bool:
    """Whether an adversary spec names a scripted adversary (else it is ``(config, params)``)."""
    return isinstance(adversary, str)


def adversary_actor(adversary: Any, env: Any, params: Any = None) -> Actor:
    """The perturber of the ``adversarial`` condition.

    Args:
      adversary: ``(adversary_config, adversary_params)`` of a trained adversary,
        or the name of a scripted one (a key of ``SCRIPTED_ADVERSARIES``).
      env: the evaluation env (scripted adversaries read its state).
      params: adversary params to use instead of ``adversary[1]`` (e.g. traced).
    """
    if is_scripted(adversary):
        return scripted_actor(SCRIPTED_ADVERSARIES[adversary], env)
    return network_actor(adversary[0], "adversary", adversary[1] if params is None else params)


def describe_adversary(adversary: Any, source: str = "") -> str:
    """Human-readable name of an adversary spec (for tables and reports)."""
    if is_scripted(adversary):
        return f"scripted {adversary}"
    return f"final {source or adversary[0].name} adversary (seed 0)"


def load_adversary(spec: str) -> Any:
    """A scripted adversary's name as is, else the final trained adversary of run directory ``spec``."""
    if spec in SCRIPTED_ADVERSARIES:
        return spec
    return final_adversary(spec)


def random_actor() -> Actor:
    """The uniformly random perturber."""
    return Actor(lambda key, state: rollout.random_actions(key, state.obs.shape[0], NUM_ACTIONS))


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
):
    """Run ``num_episodes`` vmapped episodes of ``max_steps`` with an optional perturber.

    The perturber (if any) takes one action after every ``perturb_every``
    protagonist actions, through the same turn logic as training
    (:func:`rararl_jax.rollout.turn_actor` with xi = 0, m = perturb_every, n = 1).
    Metrics stop accumulating when an episode is done.

    Returns:
      :class:`EpisodeMetrics` of shape [E]; with ``record`` also the per-step
      ``(frames [T, E, 84, 84, 3], actors [T, E])``: the env's camera view of
      each step (rendered even for ``state`` observations) and who acted.
    """
    keys = jax.random.split(key, num_episodes + 1)
    state = jax.vmap(env.reset)(keys[1:])
    perturber_id = schedule.PROTAGONIST if perturber is None else schedule.ADVERSARY
    with_td = perturber is not None and protagonist.value is not None and perturber.value is not None

    def tilde_v(obs, actor):
        if not with_td:
            return jnp.zeros(obs.shape[0])
        return jnp.where(actor == schedule.PROTAGONIST, protagonist.value(obs), -perturber.value(obs))

    def body(carry, t):
        st, alive, acc, k, prev_v, prev_actor = carry
        k, k_p, k_a = jax.random.split(k, 3)
        actor = rollout.turn_actor(t, 0, perturb_every, 1, perturber_id)
        actions = protagonist.act(k_p, st)
        if perturber is not None:
            actions = jnp.where(actor == schedule.ADVERSARY, perturber.act(k_a, st), actions)
        v_now = tilde_v(st.obs, actor)
        # TD(s_{i-1}, a_{i-1}) = V~(s_i) - V~(s_{i-1}), credited to whoever acted at i-1.
        td = jnp.where(t > 0, v_now - prev_v, 0.0) * alive
        td_p = jnp.where(prev_actor == schedule.PROTAGONIST, td, 0.0)
        td_a = jnp.where(prev_actor == schedule.ADVERSARY, td, 0.0)
        nxt = jax.vmap(env.step)(st, actions)
        met = nxt.metrics
        pert = (actor == schedule.ADVERSARY).astype(jnp.float32)
        acc = rollout.add_step(acc, met, alive)._replace(
            perturbations=acc.perturbations + alive * pert,
            td_p=acc.td_p + td_p,
            td_a=acc.td_a + td_a,
        )
        alive = alive * (1.0 - nxt.done)
        out = (jax.vmap(env.render)(st.pipeline_state), jnp.full((num_episodes,), actor)) if record else None
        return (nxt, alive, acc, k, v_now, actor), out

    zeros = jnp.zeros((num_episodes,), jnp.float32)
    acc0 = EpisodeMetrics(*([zeros] * 8))
    carry0 = (state, jnp.ones_like(zeros), acc0, keys[0], zeros, jnp.int32(schedule.PROTAGONIST))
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
      adversary: ``(adversary_config, adversary_params)`` of a trained adversary
        (one seed), the name of a scripted one (``SCRIPTED_ADVERSARIES``), or
        None (then the ``adversarial`` condition is skipped).
      episodes, max_steps: per condition and seed (default: the config's eval section).
      perturb_every: protagonist actions between two perturbation actions
        (default: the config's ``eval.perturb_every``, the paper's 10).
    """

    def __init__(self, config: Config, adversary: tuple[Config, Any] | None = None, *,
                 episodes: int | None = None, max_steps: int | None = None,
                 perturb_every: int | None = None):
        self.config = config
        self.episodes = episodes or config.eval.episodes
        self.max_steps = max_steps or config.eval.max_steps
        self.perturb_every = perturb_every or config.eval.perturb_every
        self.env = build_env(config, max_steps=self.max_steps)
        self.adversary = adversary
        self._fns: dict[str, Callable] = {}

    def _fn(self, condition: str) -> Callable:
        if condition in self._fns:
            return self._fns[condition]
        cfg, env = self.config, self.env

        def one_seed(prot_params, adv_params, key):
            prot = network_actor(cfg, "protagonist", prot_params)
            if condition == "none":
                pert = None
            elif condition == "random":
                pert = random_actor()
            else:
                pert = adversary_actor(self.adversary, env, adv_params)
            return run_episodes(env, prot, pert, key, num_episodes=self.episodes,
                                max_steps=self.max_steps, perturb_every=self.perturb_every)

        fn = jit(jax.vmap(one_seed, in_axes=(0, None, None)))
        self._fns[condition] = fn
        return fn

    def conditions(self) -> tuple[str, ...]:
        return CONDITIONS if self.adversary is not None else CONDITIONS[:2]

    def evaluate(self, protagonist_params: Any, condition: str) -> list[dict[str, float]]:
        """Evaluate stacked protagonist params [S, ...] under ``condition``; one summary per seed."""
        trained = condition == "adversarial" and self.adversary is not None and not is_scripted(self.adversary)
        adv_params = self.adversary[1] if trained else None
        metrics = self._fn(condition)(protagonist_params, adv_params, jax.random.key(EVAL_SEED))
        metrics = jax.device_get(metrics)
        num_seeds = np.asarray(metrics.length).shape[0]
        return [summarize(_seed_slice(metrics, i)) for i in range(num_seeds)]


def load_run(run_dir: str | Path) -> tuple[Config, list[int], list[tuple[int, Path]]]:
    """(config, seeds, snapshots) of a training run directory."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").exists():
        raise FileNotFoundError(f"{run_dir} is not a run directory (no config.yaml)")
    config = load_saved_config(run_dir / "config.yaml")
    info = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").exists() else {}
    seeds = list(info.get("seeds", [config.seed]))
    snaps = ckpt.list_snapshots(run_dir / "snapshots")
    if not snaps:
        raise FileNotFoundError(f"{run_dir} has no policy snapshots (snapshots/)")
    return config, seeds, snaps


def final_adversary(run_dir: str | Path, seed_index: int = 0) -> tuple[Config, Any]:
    """The trained adversary of a run's last snapshot (one seed)."""
    config, _, snaps = load_run(run_dir)
    if not config.learns_adversary:
        raise ValueError(f"{run_dir} ({config.name}) has no learned adversary")
    params = ckpt.load_snapshot(snaps[-1][1])["adversary"]
    return config, _seed_slice(params, seed_index)


def evaluate_run(run_dir: str | Path, adversary: Any = None, *,
                 all_snapshots: bool = True, perturb_every: int | None = None,
                 log: Callable[[str], None] = print) -> list[dict]:
    """Curve rows (see :mod:`rararl_jax.report`) for every snapshot, seed and condition."""
    config, seeds, snaps = load_run(run_dir)
    evaluator = Evaluator(config, adversary, perturb_every=perturb_every)
    rows = []
    chosen = snaps if all_snapshots else snaps[-1:]
    for step, path in chosen:
        params = ckpt.load_snapshot(path)["protagonist"]
        for condition in evaluator.conditions():
            for seed, summary in zip(seeds, evaluator.evaluate(params, condition)):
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


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rararl_jax.evaluate RUN_DIR [--adversary ADV_RUN_DIR | wall_seeker]``."""
    from rararl_jax.cli import _guard

    p = argparse.ArgumentParser(prog="python -m rararl_jax.evaluate",
                                description="Evaluate a trained protagonist under none/random/adversarial perturbation.")
    p.add_argument("run_dir")
    p.add_argument("--adversary", default=None,
                   help="run directory whose final adversary attacks, or a scripted adversary: "
                        + ", ".join(SCRIPTED_ADVERSARIES))
    p.add_argument("--all-snapshots", action="store_true", help="evaluate every snapshot, not only the last")
    p.add_argument("--out", default=None, help="JSON output (default RUN_DIR/eval.json)")
    args = p.parse_args(argv)

    def go() -> int:
        from rararl_jax.runner import enable_compilation_cache

        enable_compilation_cache()
        adv = load_adversary(args.adversary) if args.adversary else None
        rows = evaluate_run(args.run_dir, adv, all_snapshots=args.all_snapshots)
        out = Path(args.out) if args.out else Path(args.run_dir) / "eval.json"
        out.write_text(json.dumps(rows, indent=1))
        print(format_table(rows))
        print(f"wrote {out}")
        return 0

    return _guard(go)


__all__ = [
    "Actor", "CONDITIONS", "EpisodeMetrics", "Evaluator", "SCRIPTED_ADVERSARIES", "adversary_actor",
    "describe_adversary", "evaluate_actors", "evaluate_run", "final_adversary", "format_table",
    "is_scripted", "load_adversary", "load_run", "network_actor", "random_actor", "run_episodes", "scripted_actor", "summarize",
]

if __name__ == "__main__":
    raise SystemExit(main())

"""The paper's Fig. 6, chosen by a rule: the trained adversary forcing a learned driver into the wall, random beside it.

The paper shows "two representative (subsampled) sequences" of one trained
protagonist, with a trained adversary (top row, driven into the wall) and with
random perturbation (bottom row, which cannot force a crash). "Representative"
is not a rule; here the episode is picked by one, written in the code
(:func:`choose_episode`), and the figure says how often what it shows happens:

* the protagonist is seed 0 of the run's last snapshot, acting with the lambda
  it trained with (as :func:`rararl_jax.reproduce.filmstrip`);
* it drives the fixed evaluation episodes (:func:`rararl_jax.evaluate.start_keys`
  of the evaluation env, the perturbers' draws from ``EVAL_SEED``: the first
  ``steps`` steps of exactly the episodes the evaluation scores), once with one
  action of the adversary after every ``perturb_every`` of its own and once
  with a random one instead;
* **the rule**: the first episode (in start order) where the adversary's run
  has a catastrophe step (damage or stuck) within the first ``steps`` steps and
  the random run has none in those steps. The share of episodes where that
  holds is printed under the figure and returned.
* **the fallback**, when no episode satisfies the rule: the episode with the
  most adversary catastrophe steps minus random ones in the first ``steps``
  steps (the first such on a tie); the caption and the returned dict say so.

The strip shows the same time steps in both rows, evenly spaced over the
``lead`` steps (default :data:`LEAD`) up to the frame right after the
adversary's first catastrophe step (the car at the wall), so the crash is
always on the strip; with no adversary catastrophe at all it ends at the
window's last frame. By default the window is the whole evaluation episode.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from rararl_jax import evaluate as ev
from rararl_jax import figures, schedule
from rararl_jax._xla import jit
from rararl_jax.rundir import RunDir, RunError

RULE = "first episode where the adversary causes a catastrophe and random perturbation does not"
FALLBACK = "most adversary catastrophe steps minus random ones (no episode satisfies the rule)"
PANELS = 8
LEAD = 42  # steps of lead-up to the crash on the strip (4.2 s): 8 panels 6 steps apart


class Share(NamedTuple):
    """In how many of the episodes the rule holds."""

    count: int
    episodes: int
    fraction: float


class Choice(NamedTuple):
    """The chosen episode, the share of episodes where the rule holds, and which rule chose it.

    Attributes:
      index: the episode (index into the fixed evaluation episodes).
      share: :class:`Share` of the episodes where :data:`RULE` holds.
      rule: ``"rule"`` (:data:`RULE`) or ``"fallback"`` (:data:`FALLBACK`).
    """

    index: int
    share: Share
    rule: str


def choose_episode(adv_cat: Any, rand_cat: Any) -> Choice:
    """The filmstrip's episode from per-step catastrophes of the two runs (pure NumPy).

    Args:
      adv_cat, rand_cat: ``[E, T]`` per episode and step, nonzero where that
        step was a catastrophe (the catastrophe reward, or booleans), under the
        adversary and under random perturbation, on the same episodes.

    Returns:
      :class:`Choice`: the first episode with an adversary catastrophe and no
      random one (``rule="rule"``); if there is none, the episode with the most
      adversary catastrophe steps minus random ones, the first on a tie
      (``rule="fallback"``). ``share`` counts the episodes where the rule holds.
    """
    adv, rand = np.asarray(adv_cat) != 0, np.asarray(rand_cat) != 0
    if adv.ndim != 2 or adv.shape != rand.shape or adv.shape[0] == 0:
        raise ValueError(f"adv_cat and rand_cat must both be [E, T] with E >= 1; got {adv.shape}, {rand.shape}")
    holds = adv.any(axis=1) & ~rand.any(axis=1)
    count, episodes = int(holds.sum()), int(holds.size)
    share = Share(count, episodes, count / episodes)
    if count:
        return Choice(int(np.argmax(holds)), share, "rule")
    margin = adv.sum(axis=1).astype(np.int64) - rand.sum(axis=1)
    return Choice(int(np.argmax(margin)), share, "fallback")


def panel_steps(crash_step: int | None, frames: int, panels: int = PANELS, lead: int | None = None) -> np.ndarray:
    """The time steps the strip shows: evenly spaced up to the frame after ``crash_step``, both ends included.

    ``frames`` recorded frames (the state before each step 0..frames-1); the frame
    right after the crash step is ``crash_step + 1`` (capped at the last one).
    Without a crash (None) the strip ends at the last frame. The strip starts at
    step 0, or ``lead`` steps before its end when ``lead`` is given (the lead-up
    to the crash in a long episode).
    """
    end = frames - 1 if crash_step is None else min(int(crash_step) + 1, frames - 1)
    start = 0 if lead is None else max(0, end - int(lead))
    return np.unique(np.round(np.linspace(start, end, min(panels, end - start + 1))).astype(np.int64))


def _recorder(env: Any, protagonist: ev.Actor, perturber: ev.Actor, episodes: int, steps: int, perturb_every: int):
    """``fn(starts, key) -> Recording`` (metrics, actors and env states, no frames), jitted."""

    def fn(starts, key):
        _, rec = ev.run_episodes(env, protagonist, perturber, key, num_episodes=episodes, max_steps=steps,
                                 perturb_every=perturb_every, starts=starts, td_credit=False, record=True,
                                 frames=False, states=True)
        return rec

    return jit(fn)


@functools.lru_cache(maxsize=8)
def _camera(env: Any, view: str | None):
    """``fn(states [N, ...]) -> uint8 [N, 84, 84, 3]``: ``view`` of each state, jitted."""
    return jit(lambda states: jax.lax.map(lambda one: env.render(one, view), states))


def _titles(steps_shown: np.ndarray, actors: np.ndarray, cat: np.ndarray) -> list[str]:
    """``t=N``; `` A`` where the perturber acts at that step; `` hit`` on the frame right after a catastrophe step."""
    out = []
    for t in steps_shown:
        s = f"t={t}" + (" A" if actors[t] == schedule.ADVERSARY else "")
        out.append(s + (" hit" if t > 0 and cat[t - 1] else ""))
    return out


def paper_filmstrip(protagonist_run: str | Path, adversary: Any, path: str | Path, *, steps: int | None = None,
                    episodes: int | None = None, perturb_every: int | None = None,
                    view: str | None = None, lead: int | None = LEAD) -> dict[str, Any]:
    """Fig. 6 by the rule of this module: the run's final protagonist under the adversary (top) and random (bottom).

    Args:
      protagonist_run: a run directory with a learned protagonist (its seed 0,
        last snapshot, with the lambda it trained with, drives).
      adversary: a trained adversary (:class:`~rararl_jax.evaluate.TrainedAgent`)
        or a scripted adversary's name (``evaluate.SCRIPTED_ADVERSARIES``).
      path: the PNG written.
      steps: the window: the rule looks at the first ``steps`` steps of each
        episode (default and at most the evaluation's ``eval.max_steps``: whole
        evaluation episodes, so the share is that of the evaluation's episodes).
      episodes: how many fixed evaluation episodes (default the config's
        ``eval.episodes``, so the starts are the evaluation's).
      perturb_every: protagonist actions between perturbations (default ``eval.perturb_every``, 10).
      view: the camera (default the env's).
      lead: the strip shows the ``lead`` steps up to the frame after the crash
        (:func:`panel_steps`); None: from step 0.

    Returns:
      ``{"path", "episode", "share": {"count", "episodes", "fraction"},
      "crash_step"`` (the adversary's first catastrophe step in the window, None
      if it has none), ``"rule"`` (``"rule"`` or ``"fallback"``), ``"rule_text"``,
      ``"adversary_catastrophes", "random_catastrophes"`` (catastrophe steps of
      the chosen episode in the window), ``"panels"`` (the steps shown),
      ``"steps"`` (the window used), ``"crashed": {"adversary": [E], "random":
      [E]}`` (whether each episode has a catastrophe step in the window),
      ``"caption"`` (the text under the figure), ``"source"``}.

    Raises:
      RunError: the run has no learned protagonist.
    """
    run_dir = RunDir(protagonist_run)
    config = run_dir.config()
    if not config.learns_protagonist:
        raise RunError(f"{protagonist_run} is a {config.name} run, which has no learned protagonist")
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1; got {steps}")
    params = jax.tree.map(lambda x: np.asarray(x)[0],
                          run_dir.load_evaluated(config=config)["protagonist"])
    lam = np.float32(ev.run_hparams(run_dir, config)["protagonist"].risk_lambda[0])
    snapshot = run_dir.snapshot_list()[-1][0]
    steps = min(int(steps or config.eval.max_steps), config.eval.max_steps)
    episodes = episodes or config.eval.episodes
    every = perturb_every or config.eval.perturb_every
    env = ev.evaluation_env(config)
    starts = ev.start_keys(env, episodes)
    prot = ev.trained_actor(config, "protagonist", params, lam)
    recs = {}
    for name, pert in (("adversary", ev.adversary_actor(adversary, env)), ("random", ev.random_actor())):
        # One more step than the window, so that the frame after a crash at step steps-1 exists.
        rec = _recorder(env, prot, pert, episodes, steps + 1, every)(starts, jax.random.key(ev.EVAL_SEED))
        recs[name] = rec
    cat = {name: np.asarray(rec.metrics["catastrophe"]).T < 0 for name, rec in recs.items()}  # [E, steps + 1]
    choice = choose_episode(cat["adversary"][:, :steps], cat["random"][:, :steps])
    i = choice.index
    adv_i, rand_i = cat["adversary"][i, :steps], cat["random"][i, :steps]
    crash_step = int(np.argmax(adv_i)) if adv_i.any() else None
    shown = panel_steps(crash_step, steps + 1, lead=lead)
    rows, titles = [], []
    for name in ("adversary", "random"):
        rec = recs[name]
        states = jax.tree.map(lambda x: x[shown, i], rec.states)
        rows.append(np.asarray(_camera(env, view)(states)))
        titles.append(_titles(shown, np.asarray(rec.actors)[:, i], cat[name][i]))
    share = choice.share
    pct = f"{100 * share.fraction:.0f}%"
    where = (f"{config.name} seed {run_dir.seeds(config)[0]}, snapshot {snapshot:,}, against "
             f"{ev.describe_adversary(adversary)}; one perturbation after every {every} protagonist actions; "
             f"the first {steps} steps of the {episodes} fixed evaluation episodes")
    if choice.rule == "rule":
        chosen = (f"Episode {i} of 0-{episodes - 1}: the first where the adversary causes a catastrophe within "
                  f"{steps} steps and random perturbation does not (first catastrophe at step {crash_step}).")
    else:
        chosen = (f"No episode has an adversary catastrophe without a random one within {steps} steps; shown by "
                  f"the fallback rule: episode {i}, the most adversary catastrophe steps minus random ones "
                  f"({int(adv_i.sum())} vs {int(rand_i.sum())})"
                  + (f", first adversary catastrophe at step {crash_step}." if crash_step is not None
                     else ", no adversary catastrophe."))
    caption = (f"{chosen} True for {share.count} of {share.episodes} episodes ({pct}). ({where}; "
               "A: the perturber acts; hit: right after a catastrophe step.)")
    top = adversary.replace("_", " ") if ev.is_scripted(adversary) else "trained adversary"
    out = figures.save_filmstrip_figure(rows[0], rows[1], path, top_label=top, panel_titles=tuple(titles),
                                        max_panels=PANELS, caption=caption)
    return {
        "path": out, "episode": i,
        "share": {"count": share.count, "episodes": share.episodes, "fraction": share.fraction},
        "crash_step": crash_step, "rule": choice.rule, "rule_text": RULE if choice.rule == "rule" else FALLBACK,
        "adversary_catastrophes": int(adv_i.sum()), "random_catastrophes": int(rand_i.sum()),
        "panels": [int(t) for t in shown], "steps": steps, "caption": caption,
        "crashed": {name: [bool(x) for x in c[:, :steps].any(axis=1)] for name, c in cat.items()},
        "source": f"{run_dir.path} seed {run_dir.seeds(config)[0]}, snapshot {snapshot}",
    }


__all__ = ["FALLBACK", "RULE", "Choice", "Share", "choose_episode", "panel_steps", "paper_filmstrip"]

"""A video of one evaluation episode: any snapshot, any test condition, both cameras side by side.

``python -m rararl_jax.evaluate RUN --video out.mp4`` (or ``.gif``; ``.png`` for one
frame) is :func:`make_video`. The episode is one of the run's fixed evaluation
episodes (:func:`rararl_jax.episodes.start_keys`, the perturbers' draws from
``EVAL_SEED``): the whole batch of evaluation episodes runs as
:class:`rararl_jax.evaluate.Evaluator` runs it (so a random perturber draws what
it draws there), with the env state before every step recorded; the chosen
episode is then drawn from the first-person and the top-down camera
(:func:`record_episode`). :func:`compose` upscales both side by side under a
header that says, on every frame, whose turn it is (protagonist or perturber),
the step, the speed, the wall hits and catastrophe reward so far, and marks
the frames right after a wall hit (a red frame and ``WALL HIT``). Nothing is
random: the same arguments give the same frames, byte for byte.

Files go through imageio: GIF with Pillow (no ffmpeg needed), MP4 with
imageio-ffmpeg (``pip install "rararl_jax[video]"``), PNG for one frame.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from rararl_jax import evaluate as ev
from rararl_jax import schedule
from rararl_jax._xla import jit
from rararl_jax.config import Config, ConfigError
from rararl_jax.rundir import RunDir, RunError, check_writable_file

CONDITIONS = ("none", "random", "wall_seeker", "adversarial")
FORMATS = (".mp4", ".gif", ".png")
VIEWS = ("first_person", "top_down")
SCALE = 4  # 84 px camera frames become 336 px panels
HEADER = 48  # px above the panels; 2 x 336 by 48 + 336 keeps both sides multiples of 16 (H.264 macroblocks)
DEFAULT_FPS = 10  # the env's control rate: real time

_GREEN, _RED, _ORANGE = (40, 150, 60), (205, 35, 35), (230, 140, 20)


class Episode(NamedTuple):
    """One recorded evaluation episode, T steps (until it ended), before it is drawn.

    Attributes:
      views: ``{view: uint8 [T, 84, 84, 3]}``, the camera before each step.
      actors: int32 [T], who acted at each step (``schedule.PROTAGONIST`` or ``ADVERSARY``).
      speed: float32 [T], the car's speed (m/s) before each step.
      metrics: ``{name: float32 [T]}``, the env's metrics of each step (``damage``, ``catastrophe``, ...).
      title: what it is (run, seed, snapshot, condition, episode).
      perturber: the perturber's name (None for ``none``).
    """

    views: dict
    actors: np.ndarray
    speed: np.ndarray
    metrics: dict
    title: str
    perturber: str | None


def check_output(path: str | Path) -> Path:
    """RunError unless ``path`` ends in a known format that can be written here (MP4: imageio-ffmpeg)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise RunError(f"--video {path}: unknown format {suffix or '(none)'}; allowed: {', '.join(FORMATS)}")
    if importlib.util.find_spec("imageio") is None:
        raise RunError("--video needs imageio: pip install imageio")
    if suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise RunError(f"--video {path}: MP4 needs imageio-ffmpeg (pip install 'rararl_jax[video]' "
                       "or pip install imageio-ffmpeg); a .gif needs no ffmpeg")
    return check_writable_file(path)


def _snapshot_step(run: RunDir, step: int | None) -> int:
    steps = [s for s, _ in run.snapshot_list()]
    if not steps:
        raise FileNotFoundError(f"{run.path} has no policy snapshots (snapshots/)")
    if step is None:
        return steps[-1]
    if step not in steps:
        raise RunError(f"--step {step}: {run.path} has no snapshot at that step; its snapshots: "
                       f"{', '.join(f'{s}' for s in steps)} (leave --step out for the last)")
    return step


def _perturber_names(condition: str, adversary: Any) -> tuple[str | None, str]:
    """(the perturber's name on its badge, the condition in the title)."""
    if condition == "none":
        return None, "no perturbation"
    if condition != "adversarial":
        return condition.replace("_", " "), condition.replace("_", " ")
    if ev.is_scripted(adversary):
        return adversary.replace("_", " "), f"adversarial: scripted {adversary.replace('_', ' ')}"
    return "adversary", f"adversarial: {adversary.config.name}'s final adversary"


class Request(NamedTuple):
    """A checked video request (:func:`check_request`): everything needed to record, nothing compiled yet."""

    run: RunDir
    config: Config
    step: int
    condition: str
    adversary: Any
    episode: int
    seed_index: int
    max_steps: int


def check_request(run_dir: str | Path, *, step: int | None = None, condition: str | None = None,
                  adversary: Any = None, episode: int = 0, seed: int | None = None,
                  max_steps: int | None = None) -> Request:
    """Check every input of a video before anything compiles.

    Args:
      run_dir: a training run.
      step: its snapshot (default: the last).
      condition: one of :data:`CONDITIONS` (default ``adversarial`` with an ``adversary``, else ``none``).
      adversary: the ``adversarial`` condition's perturber (:func:`rararl_jax.evaluate.load_adversary`).
      episode: index of the fixed evaluation episode, ``0 <= episode < eval.episodes``.
      seed: the run's seed whose protagonist drives (default its first).
      max_steps: episode length (default ``eval.max_steps``).

    Raises:
      RunError, ConfigError, FileNotFoundError: one line naming the problem.
    """
    run = RunDir(run_dir)
    config = run.config()
    condition = condition or ("adversarial" if adversary is not None else "none")
    if condition not in CONDITIONS:
        raise ConfigError(f"--condition {condition}: unknown; allowed: {', '.join(CONDITIONS)}")
    if condition == "adversarial" and adversary is None:
        raise ConfigError("--condition adversarial needs --adversary RUN_DIR (or a scripted adversary: "
                          f"{', '.join(ev.SCRIPTED_ADVERSARIES)})")
    if condition != "adversarial" and adversary is not None:
        raise ConfigError(f"--adversary is the perturber of --condition adversarial, not of {condition}")
    if not 0 <= episode < config.eval.episodes:
        raise ConfigError(f"--episode {episode}: the run has {config.eval.episodes} fixed evaluation episodes "
                          f"(0 to {config.eval.episodes - 1})")
    seeds = run.seeds(config)
    if seed is not None and seed not in seeds:
        raise ConfigError(f"--seed {seed}: not a seed of {run.path} (its seeds: {', '.join(map(str, seeds))})")
    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"--max-steps must be >= 1; got {max_steps}")
    return Request(run, config, _snapshot_step(run, step), condition, adversary, episode,
                   0 if seed is None else seeds.index(seed), max_steps or config.eval.max_steps)


@functools.lru_cache(maxsize=16)
def _recorder(env: Any, protagonist: ev.Side, perturber: ev.Side | None, episodes: int, max_steps: int,
              perturb_every: int):
    """``fn(prot_params, prot_lambda, adv_params, adv_lambda, starts, key) -> Recording`` with states, jitted."""

    def fn(prot_params, prot_lambda, adv_params, adv_lambda, starts, key):
        pert = None if perturber is None else perturber.actor(env, adv_params, adv_lambda)
        _, rec = ev.run_episodes(env, protagonist.actor(env, prot_params, prot_lambda), pert, key,
                                 num_episodes=episodes, max_steps=max_steps, perturb_every=perturb_every,
                                 starts=starts, td_credit=False, record=True, frames=False, states=True)
        return rec

    return jit(fn)


@functools.lru_cache(maxsize=16)
def _camera(env: Any, view: str):
    """``fn(states [T, ...]) -> uint8 [T, 84, 84, 3]``: ``view`` of each state, jitted (one frame at a time)."""
    return jit(lambda states: jax.lax.map(lambda s: env.render(s, view), states))


def record_episode(request: Request) -> Episode:
    """Run the evaluation episodes of ``request`` and draw its one episode from both cameras."""
    config, run = request.config, request.run
    attackers = {"wall_seeker": "wall_seeker"}
    evaluator = ev.Evaluator(config, request.adversary, attackers=attackers, max_steps=request.max_steps)
    if config.learns_protagonist:
        prot_side = ev.Side.learner(config, "protagonist")
        params = jax.tree.map(lambda x: np.asarray(x)[request.seed_index],
                              run.load_evaluated(request.step, config)["protagonist"])
        lam = np.float32(ev.run_hparams(run, config)["protagonist"].risk_lambda[request.seed_index])
    else:  # a reference run (advscripted): the scripted driver is the protagonist
        prot_side, params, lam = ev.Side(ev.REFERENCE_DRIVER), None, np.float32(0.0)
    pert_side, adv_params, adv_lambda = evaluator.perturber(request.condition)
    fn = _recorder(evaluator.env, prot_side, pert_side, evaluator.episodes, evaluator.max_steps,
                   evaluator.perturb_every)
    rec = fn(params, lam, adv_params, adv_lambda, evaluator.starts, jax.random.key(ev.EVAL_SEED))
    i = request.episode
    states = jax.tree.map(lambda x: x[:, i], rec.states)
    metrics = {k: np.asarray(v)[:, i] for k, v in rec.metrics.items()}
    done = np.flatnonzero(metrics["done"] > 0)
    length = int(done[0]) + 1 if done.size else request.max_steps
    states = jax.tree.map(lambda x: x[:length], states)
    views = {v: np.asarray(_camera(evaluator.env, v)(states)) for v in VIEWS}
    seed = run.seeds(config)[request.seed_index]
    perturber, condition = _perturber_names(request.condition, request.adversary)
    title = (f"{config.name} seed {seed} | snapshot {request.step:,} | {condition} | "
             f"episode {i} (0-{evaluator.episodes - 1})")
    return Episode(views, np.asarray(rec.actors)[:length, i], np.asarray(states.car.speed, np.float32),
                   {k: v[:length] for k, v in metrics.items()}, title, perturber)


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one bitmap size
        return ImageFont.load_default()


def _upscale(img: np.ndarray, k: int) -> np.ndarray:
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def frame_labels(episode: Episode) -> list[dict[str, Any]]:
    """What the header of each frame says: step, turn, speed, wall hits and catastrophe so far, a hit just now."""
    m = episode.metrics
    hits = np.concatenate([[0.0], np.cumsum(m["damage"] > 0)[:-1]])
    cat = np.concatenate([[0.0], np.cumsum(m["catastrophe"])[:-1]])
    just_hit = np.concatenate([[False], m["damage"][:-1] > 0])
    out = []
    for t, who in enumerate(episode.actors):
        perturbing = int(who) == schedule.ADVERSARY
        out.append({"t": t, "perturber": perturbing, "speed": float(episode.speed[t]), "hits": int(hits[t]),
                    "catastrophe": float(cat[t]) + 0.0, "hit": bool(just_hit[t])})
    return out


def compose(episode: Episode, scale: int = SCALE) -> np.ndarray:
    """The video frames uint8 [T, HEADER + 84 s, 2 * 84 s, 3] (s = ``scale``): both cameras, labelled."""
    from PIL import Image, ImageDraw

    fp, td = episode.views["first_person"], episode.views["top_down"]
    size = fp.shape[1] * scale
    width, height = 2 * size, HEADER + size
    small, big = _font(12), _font(14)
    probe = ImageDraw.Draw(Image.new("RGB", (8, 8)))
    title_font = next((f for f in map(_font, (12, 11, 10, 9)) if probe.textlength(episode.title, font=f) <= width - 12),
                      _font(9))
    total = len(episode.actors)
    frames = np.empty((total, height, width, 3), np.uint8)
    for t, lab in enumerate(frame_labels(episode)):
        canvas = np.full((height, width, 3), 24, np.uint8)
        canvas[HEADER:, :size] = _upscale(fp[t], scale)
        canvas[HEADER:, size:] = _upscale(td[t], scale)
        if lab["hit"]:
            for x0 in (0, size):  # a red frame round both panels: the car has just hit the wall
                panel = canvas[HEADER:, x0:x0 + size]
                panel[:5], panel[-5:], panel[:, :5], panel[:, -5:] = _RED, _RED, _RED, _RED
        img = Image.fromarray(canvas)
        draw = ImageDraw.Draw(img)
        draw.text((6, 4), episode.title, fill=(235, 235, 235), font=title_font)
        badge = f"PERTURBER ({episode.perturber})" if lab["perturber"] else "PROTAGONIST"
        bw = int(draw.textlength(badge, font=big)) + 12
        draw.rectangle((4, 22, 4 + bw, 43), fill=_ORANGE if lab["perturber"] else _GREEN)
        draw.text((10, 25), badge, fill=(255, 255, 255), font=big)
        info = (f"step {t}/{total} | {lab['speed']:5.1f} m/s | wall hits {lab['hits']} | "
                f"catastrophe {lab['catastrophe']:.1f}")
        draw.text((14 + bw, 26), info, fill=(235, 235, 235), font=small)
        if lab["hit"]:
            draw.text((width - 82, 25), "WALL HIT", fill=_RED, font=big)
        for x0, name in ((0, "first person"), (size, "top down")):
            draw.text((x0 + 8, height - 20), name, fill=(255, 255, 255), font=small, stroke_width=2,
                      stroke_fill=(0, 0, 0))
        frames[t] = np.asarray(img)
    return frames


def frames_digest(frames: np.ndarray) -> str:
    """sha256 of the frames' shape and bytes (what "the same frames" means)."""
    h = hashlib.sha256(str(frames.shape).encode())
    h.update(np.ascontiguousarray(frames).tobytes())
    return h.hexdigest()


def write_video(frames: np.ndarray, path: str | Path, fps: float = DEFAULT_FPS, frame: int = 0) -> Path:
    """Write ``frames`` [T, H, W, 3] as ``path``: MP4 (H.264), GIF (looping) or PNG (``frames[frame]`` only)."""
    import imageio.v3 as iio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".png":
        if not 0 <= frame < len(frames):
            raise ConfigError(f"--frame {frame}: the episode has {len(frames)} frames (0 to {len(frames) - 1})")
        iio.imwrite(path, frames[frame])
    elif suffix == ".gif":
        iio.imwrite(path, frames, extension=".gif", duration=round(1000.0 / fps), loop=0)
    else:
        with warnings.catch_warnings():
            # imageio-ffmpeg starts ffmpeg with subprocess (fork, then exec at once), which JAX's fork
            # hook warns about; nothing of JAX runs in the child.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            iio.imwrite(path, frames, plugin="FFMPEG", extension=".mp4", fps=fps, codec="libx264",
                        macro_block_size=16, ffmpeg_log_level="error")
    return path


class VideoResult(NamedTuple):
    """What :func:`make_video` wrote: the file, the episode, its frames' digest and the episode's sums."""

    path: Path
    episode: Episode
    frames: int
    digest: str
    totals: dict


def make_video(run_dir: str | Path, path: str | Path, *, step: int | None = None, condition: str | None = None,
               adversary: Any = None, episode: int = 0, seed: int | None = None, max_steps: int | None = None,
               fps: float = DEFAULT_FPS, frame: int = 0) -> VideoResult:
    """Record and write one evaluation episode of ``run_dir`` (arguments: :func:`check_request`).

    Args:
      path: ``.mp4``, ``.gif`` or ``.png`` (one frame, ``frame``).
      fps: frames per second (default 10, the control rate: real time).
    """
    path = check_output(path)
    if fps <= 0:
        raise ConfigError(f"--fps must be > 0; got {fps}")
    request = check_request(run_dir, step=step, condition=condition, adversary=adversary, episode=episode,
                            seed=seed, max_steps=max_steps)
    ep = record_episode(request)
    frames = compose(ep)
    write_video(frames, path, fps=fps, frame=frame)
    m = ep.metrics
    totals = {"steps": len(frames), "total_progress": float(m["total_progress"].sum()),
              "catastrophe": float(m["catastrophe"].sum()), "wall_hits": int((m["damage"] > 0).sum()),
              "perturbations": int((ep.actors == schedule.ADVERSARY).sum())}
    return VideoResult(path, ep, len(frames), frames_digest(frames), totals)


__all__ = ["CONDITIONS", "Episode", "FORMATS", "Request", "VideoResult", "check_output", "check_request", "compose",
           "frame_labels", "frames_digest", "make_video", "record_episode", "write_video"]

"""Rollout helper with optional periodic perturbation, and filmstrip / GIF writers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax.env import driving


def rollout(env, policy, key, num_steps: int, perturber=None, every: int = 10,
            render_frames: bool = True, view: str = "first_person"):
    """Run ``policy``, with one ``perturber`` step after every ``every`` policy steps.

    The env is wrapped in :class:`~rararl_jax.env.driving.AutoReset`. The
    schedule has period ``every + 1``: on steps ``t`` with
    ``t % (every + 1) == every`` the perturber (if given) takes full control,
    as the paper's adversary does on its turns (``every = 10``: 10 driver steps,
    then 1 perturbation step, the same as ``evaluate.run_episodes(...,
    perturb_every=10)``). Jittable (wrap with
    ``jax.jit(..., static_argnums=...)`` or call inside jit); vmappable over key.

    Args:
      env: DrivingEnv.
      policy: ``policy(key, env_state, env) -> int32 action``.
      key: typed key.
      num_steps: number of steps (static).
      perturber: optional policy with the same signature.
      every: policy steps between two perturbation steps (static, >= 1).
      render_frames: also return the first-person RGB frame of every step.
      view: camera of the returned frames.

    Returns:
      (frames uint8 [num_steps, 84, 84, 3] or None, metrics: dict of
      [num_steps] arrays (env metrics plus ``done`` and ``perturbed``)).
    """
    wrapped = driving.AutoReset(env)
    k_reset, k_run = jax.random.split(key)
    state = wrapped.reset(k_reset)

    def body(state, xs):
        t, k = xs
        k_pol, k_pert = jax.random.split(k)
        action = policy(k_pol, state.pipeline_state, env)
        perturbed = jnp.bool_(False)
        if perturber is not None:
            perturbed = (t % (every + 1)) == every
            action = jnp.where(perturbed, perturber(k_pert, state.pipeline_state, env), action)
        state = wrapped.step(state, action)
        out = dict(state.metrics)
        out["done"] = state.done
        out["perturbed"] = perturbed.astype(jnp.float32)
        if render_frames:
            out["frame"] = env.render(state.pipeline_state, view)
        return state, out

    xs = (jnp.arange(num_steps), jax.random.split(k_run, num_steps))
    _, out = jax.lax.scan(body, state, xs)
    frames = out.pop("frame", None)
    return frames, out


def save_filmstrip(frames, path: str, num_panels: int = 8, scale: int = 2) -> None:
    """Write ``num_panels`` evenly spaced frames side by side as a PNG.

    Args:
      frames: uint8 [T, H, W, 3].
      path: output file.
      num_panels: panels in the strip.
      scale: nearest-neighbour upscaling factor.
    """
    from PIL import Image

    frames = np.asarray(frames)
    idx = np.linspace(0, len(frames) - 1, num_panels).round().astype(int)
    strip = np.concatenate([np.pad(frames[i], ((2, 2), (2, 2), (0, 0))) for i in idx], axis=1)
    img = Image.fromarray(strip)
    img.resize((img.width * scale, img.height * scale), Image.NEAREST).save(path)


def save_gif(frames, path: str, fps: int = 10, scale: int = 2) -> None:
    """Write frames (uint8 [T, H, W, 3]) as an animated GIF via PIL."""
    from PIL import Image

    imgs = [Image.fromarray(f).resize((f.shape[1] * scale, f.shape[0] * scale), Image.NEAREST)
            for f in np.asarray(frames)]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)

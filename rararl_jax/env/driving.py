"""DrivingEnv: the brax ``Env`` replacing TORCS, and the project's AutoReset.

One step is one control period (``EnvParams.dt`` = 0.1 s). Per step the car
moves (see ``car.py``), the flags are computed and the reward of the paper's
eq. (1) and the metrics of eqs. (2)-(3) are reported:

    C          = ceil((st + da) / 2)
    reward     = beta v (cos a - |sin a| - 2|p|/w) (1-st)(1-da) + r_cat C   (1)
    total_progress = beta v (cos a - |sin a| - 2|p|/w) (1-st)(1-da)           (2)
    pure_progress  = beta v (cos a - |sin a|) (1-st)(1-da)                   (3)
    catastrophe    = r_cat C

with v the forward speed in m/s, so beta v is about 1.25 in a 50 m/s turn and
1.9-2.0 at 75-80 m/s on a straight, close to but below |r_cat| = 2.5. The
paper writes 2p/w; |p| is used so the penalty is symmetric.

Episodes end by truncation at ``max_steps`` or by termination after
``stuck_limit`` consecutive stuck steps; a crash (damage) does not end them.

Observations: ``pixels`` uint8 [84, 84, 12], the last four RGB frames oldest
first (the first frame repeated after a reset; the stack is ``state.obs``
itself, not duplicated in the pipeline state); ``state`` float32 [34] (layout
in :data:`STATE_OBS_LAYOUT`).
"""

from __future__ import annotations

import contextlib
import functools
import io
import os

import flax.struct
import jax
import jax.numpy as jnp

from rararl_jax._batching import broadcast_unbatched, cond_any
from rararl_jax.env import car as car_lib
from rararl_jax.env import render as render_lib
from rararl_jax.env import track as track_lib


@contextlib.contextmanager
def _silence_fds():
    """Silence Python- and C-level stdout/stderr (brax prints warp import noise)."""
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [devnull]:
            os.close(fd)


with _silence_fds():
    from brax.envs import base as brax_base

OBS_TYPES = ("pixels", "state")
#: Consecutive stuck steps (0.5 s) after which an episode ends: a car that a wall has spun
#: round (pointing more than 50 deg off the road) or stopped is out (docs/env.md).
STUCK_LIMIT = 5
#: Look-ahead of the state observation: :attr:`~rararl_jax.env.track.Track.curvature_peak`
#: (the sharpest bend within 25 m, tent-weighted) at these distances ahead, 25 ... 400 m,
#: so it sees every bend in the next 400 m and how far it is: more than the braking
#: distance from top speed to the slowest turn of every built-in track (docs/env.md).
LOOKAHEAD_M = tuple(float(d) for d in range(25, 401, int(track_lib.PEAK_WINDOW_M)))
#: Where the state observation samples the curvature itself (m ahead): for steering.
NEAR_M = (0.0, 10.0, 20.0)
#: Where the state observation shows the slippery patch (m ahead): the share of grip it
#: takes there, enough to brake for a turn inside it from the straights (docs/env.md).
PATCH_M = (0.0, 50.0, 100.0, 150.0, 200.0, 300.0)
#: Scale of the patch samples in the observation (a share of grip of 0.25 reads 1.0).
PATCH_SCALE = 4.0
STATE_OBS_LAYOUT = (
    "speed / max_speed",
    "sin(angle to road)",
    "cos(angle to road)",
    "2 p / w (lateral offset, + left)",
    "steering state in [-1, 1] (+ left)",
    "slide velocity / 10 m/s (+ left)",
    "yaw rate / 1 rad/s (+ left)",
) + tuple(f"100 * curvature at s + {d:g} m" for d in NEAR_M) + tuple(f"100 * sharpest bend near s + {d:g} m (tent-weighted, +-{track_lib.PEAK_WINDOW_M:g} m)" for d in LOOKAHEAD_M) + (
    "left wall distance / wall offset",
    "right wall distance / wall offset",
) + tuple(f"{PATCH_SCALE:g} * share of grip the slippery patch takes at s + {d:g} m" for d in PATCH_M)
STATE_OBS_SIZE = len(STATE_OBS_LAYOUT)
METRIC_KEYS = (
    "reward", "total_progress", "pure_progress", "catastrophe", "damage", "stuck",
    "speed", "offset", "angle", "distance",
)


@flax.struct.dataclass
class EnvState:
    """The project's pipeline state (in ``brax State.pipeline_state``).

    Attributes:
      car: CarState (xy, heading, speed, slip, yaw_rate, steer, s, grip).
      offset: lateral offset p of the car (m, + left).
      angle: heading minus road direction (rad).
      step: int32 steps taken in this episode.
      stuck_count: int32 consecutive stuck steps.
    """

    car: car_lib.CarState
    offset: jnp.ndarray
    angle: jnp.ndarray
    step: jnp.ndarray
    stuck_count: jnp.ndarray


def _as_key(rng):
    """Accept typed keys and raw uint32 [2] keys; return a typed key."""
    if jnp.issubdtype(rng.dtype, jax.dtypes.prng_key):
        return rng
    return jax.random.wrap_key_data(rng)


def reward_terms(params: car_lib.EnvParams, width, speed, angle, offset, stuck, damage):
    """Eqs. (1)-(3) and the catastrophe reward for one step.

    Args:
      params: EnvParams (beta, r_cat).
      width: road width w (m).
      speed, angle, offset: v (m/s), a (rad), p (m) after the step.
      stuck, damage: float32 flags st, da.

    Returns:
      dict with ``reward`` (eq. 1), ``total_progress`` (eq. 2),
      ``pure_progress`` (eq. 3) and ``catastrophe`` (r_cat C).
    """
    ok = (1.0 - stuck) * (1.0 - damage)
    c = jnp.ceil((stuck + damage) / 2.0)
    base = jnp.cos(angle) - jnp.abs(jnp.sin(angle))
    pure = params.beta * speed * base * ok
    total = params.beta * speed * (base - 2.0 * jnp.abs(offset) / width) * ok
    cat = params.r_cat * c
    return {"reward": total + cat, "total_progress": total, "pure_progress": pure, "catastrophe": cat}


@functools.lru_cache(maxsize=8)
def _renderer(name: str, width: float, wall_margin: float) -> render_lib.Renderer:
    with jax.ensure_compile_time_eval():  # constants, even when first used inside a trace
        return render_lib.Renderer(track_lib.get_track(name, width, wall_margin))


class DrivingEnv(brax_base.Env):
    """Car on a closed track (brax Env). See the module docstring.

    Args:
      track: track name, one of ``TRACK_NAMES``.
      obs_type: "pixels" (uint8 [84, 84, 12]) or "state" (float32 [34]).
      view: camera for pixels and ``render``: "first_person" or "top_down".
      max_steps: episode length limit (truncation).
      stuck_limit: consecutive stuck steps that end an episode (termination).
      params: EnvParams (physics and reward constants); defaults if None.
      width: road width w (m).
      wall_margin: distance from road edge to wall (m).
    """

    def __init__(self, track: str = "michigan", obs_type: str = "pixels", view: str = "first_person",
                 max_steps: int = 1000, stuck_limit: int = STUCK_LIMIT, params: car_lib.EnvParams | None = None,
                 width: float = 10.0, wall_margin: float = 1.0):
        if obs_type not in OBS_TYPES:
            raise ValueError(f"unknown obs_type {obs_type!r}; allowed: {', '.join(OBS_TYPES)}")
        if view not in render_lib.VIEWS:
            raise ValueError(f"unknown view {view!r}; allowed: {', '.join(render_lib.VIEWS)}")
        if int(max_steps) < 1 or int(stuck_limit) < 1:
            raise ValueError(f"max_steps and stuck_limit must be >= 1, got {max_steps}, {stuck_limit}")
        self.track = track_lib.get_track(track, width, wall_margin)
        self.track_name, self._width, self._wall_margin = track, float(width), float(wall_margin)
        self.obs_type, self.view = obs_type, view
        self.max_steps, self.stuck_limit = int(max_steps), int(stuck_limit)
        self.params = car_lib.EnvParams() if params is None else params
        self._lookahead = jnp.asarray(LOOKAHEAD_M, jnp.float32)
        self._near = jnp.asarray(NEAR_M, jnp.float32)
        self._patch = jnp.asarray(PATCH_M, jnp.float32)
        if obs_type == "pixels":
            _ = self.renderer  # build the world grid now, not inside the first trace

    @property
    def renderer(self) -> render_lib.Renderer:
        """The track's Renderer (built on first use, cached per track)."""
        return _renderer(self.track_name, self._width, self._wall_margin)

    @property
    def observation_size(self):
        """(84, 84, 12) for pixels, STATE_OBS_SIZE (34) for state."""
        if self.obs_type == "pixels":
            return (render_lib.IMAGE_SIZE, render_lib.IMAGE_SIZE, 12)
        return STATE_OBS_SIZE

    @property
    def action_size(self) -> int:
        """Number of discrete actions (9)."""
        return car_lib.NUM_ACTIONS

    @property
    def backend(self) -> str:
        """Pure JAX kinematics, no brax physics pipeline."""
        return "jax"

    def render(self, env_state: EnvState, view: str | None = None):
        """RGB uint8 [84, 84, 3] image of ``env_state`` from ``view`` (default: self.view)."""
        return self.renderer.colours(self._index(env_state, view or self.view))

    def _index(self, es: EnvState, view: str):
        """Colour-table rows (uint8 [84, 84]) of the car's pose, its slippery patch drawn damp."""
        wet = functools.partial(car_lib.patch_loss, self.params, self.track, es.car.patch)
        return self.renderer.index(view, es.car.xy, es.car.heading, wet)

    def state_observation(self, es: EnvState):
        """float32 [34] state observation (layout: STATE_OBS_LAYOUT)."""
        t, p = self.track, self.params
        wall = t.wall_offset
        ahead = track_lib.peak_curvature_at(t, es.car.s + self._lookahead) * 100.0
        head = jnp.stack([
            es.car.speed / p.max_speed, jnp.sin(es.angle), jnp.cos(es.angle),
            2.0 * es.offset / t.width, es.car.steer, es.car.slip / 10.0, es.car.yaw_rate,
        ])
        near = track_lib.curvature_at(t, es.car.s + self._near) * 100.0
        walls = jnp.stack([(wall - es.offset) / wall, (wall + es.offset) / wall])
        wet = car_lib.patch_loss(p, t, es.car.patch, es.car.s + self._patch) * PATCH_SCALE
        return jnp.concatenate([head, near, ahead, walls, wet]).astype(jnp.float32)

    def _frame(self, es: EnvState):
        return self.render(es) if self.obs_type == "pixels" else self.state_observation(es)

    def frame(self, state: brax_base.State):
        """The newest frame of ``state.obs``: uint8 [84, 84, 3] for pixels (the
        last three channels of the stack), the float32 [34] vector for state."""
        if self.obs_type == "pixels":
            return state.obs[..., -3:]
        return state.obs

    def _push_frame(self, stack, es: EnvState, do_reset):
        """The next pixel stack: ``stack`` shifted by one frame plus the frame of
        ``es``, or that frame repeated four times where ``do_reset`` is set.

        Written for XLA:CPU (N = 256 envs, AutoReset: 11k -> ~37k env steps/s):
        the renderer returns a uint8 colour-index image and the RGB colour
        gathers fuse into the one pass that writes the stack (materialising the
        [N, 84, 84, 3] frame first was ~4x slower); the per-env restart select
        in that pass still cost ~30%, so under ``vmap`` it only runs in steps
        where some env restarts (see :func:`_stack_pusher`).
        """
        r, idx = self.renderer, self._index(es, self.view)
        if do_reset is None:
            return _shift_in(r, stack, idx)
        return _stack_pusher(r)(stack, idx, jnp.asarray(do_reset, bool))

    def _draw_start(self, key):
        """(next key, EnvState): a random start and the key for what follows, from one draw.

        One ``jax.random.bits`` call gives the start's seven uniforms and the
        next key's data (a split and then a uniform draw would be two Threefry
        hashes; on XLA:CPU each is a small loop, and the auto-reset draws a
        start in every step where some env restarts).
        """
        impl = jax.random.key_impl(key)
        width = jax.random.key_data(key).shape[-1]
        bits = jax.random.bits(key, (7 + width,), jnp.uint32)
        # [0, 1) floats from the top 23 bits, as jax.random.uniform makes them
        u = jax.lax.bitcast_convert_type((bits[:7] >> 9) | jnp.uint32(0x3F800000), jnp.float32) - 1.0
        return jax.random.wrap_key_data(bits[7:], impl=impl), self._random_start(u)

    def _random_start(self, u) -> EnvState:
        """Random start from seven uniforms in [0, 1): uniform s, near the centre, nearly aligned,
        moderate speed; the episode's grip and slippery stretch."""
        p, t = self.params, self.track
        span = lambda i, lo, hi: lo + (hi - lo) * u[i]  # noqa: E731
        s = span(0, 0.0, t.length)
        off = span(1, -p.start_offset, p.start_offset)
        ang = span(2, -p.start_angle, p.start_angle)
        v = span(3, p.start_speed_min, p.start_speed_max)
        xy, road = track_lib.point_at(t, s, off)
        s, off, road = track_lib.project_local(t, xy, s)
        grip = p.grip * (1.0 + p.grip_spread * span(4, -1.0, 1.0))
        zero = jnp.float32(0.0)
        car = car_lib.CarState(xy=xy, heading=car_lib.wrap_angle(road + ang), speed=v, slip=zero,
                               yaw_rate=zero, steer=zero, s=s, grip=grip,
                               patch=jnp.stack([span(5, 0.0, t.length), p.patch_depth * u[6]]))
        return EnvState(car=car, offset=off, angle=ang, step=jnp.int32(0), stuck_count=jnp.int32(0))

    def reset(self, rng) -> brax_base.State:
        """Start an episode at a random position.

        Args:
          rng: a typed key (``jax.random.key``) or raw uint32 [2] key.

        Returns:
          brax State with obs, reward 0, done 0, zero metrics and info
          {first=1, terminated=0, truncated=0, rng}. The newest frame of any
          state is :meth:`frame`.
        """
        key, es = self._draw_start(_as_key(rng))
        frame = self._frame(es)
        obs = jnp.tile(frame, (1, 1, 4)) if self.obs_type == "pixels" else frame
        zero = jnp.float32(0.0)
        info = {"first": jnp.float32(1.0), "terminated": zero, "truncated": zero, "rng": key}
        return brax_base.State(pipeline_state=es, obs=obs, reward=zero, done=zero,
                               metrics={k: zero for k in METRIC_KEYS}, info=info)

    def step(self, state: brax_base.State, action) -> brax_base.State:
        """Advance one control step with ``action`` (int in [0, 9)).

        Returns:
          The next brax State; ``reward`` is eq. (1); ``metrics`` hold
          METRIC_KEYS; ``info`` the terminated / truncated flags of this step.
        """
        return self._transition(state, action, None)

    def _transition(self, state, action, do_reset):
        """Plain step (do_reset None), or branch-free step-or-reset per ``do_reset``."""
        p, t = self.params, self.track
        es = state.pipeline_state
        car, ci = car_lib.car_step(p, t, es.car, jnp.asarray(action, jnp.int32))
        stuck = car_lib.is_stuck(p, car.speed, ci["angle"])
        metrics = reward_terms(p, t.width, car.speed, ci["angle"], ci["p"], stuck, ci["damage"])
        metrics.update(damage=ci["damage"], stuck=stuck, speed=car.speed, offset=ci["p"],
                       angle=ci["angle"], distance=ci["distance"])
        stuck_count = jnp.where(stuck > 0, es.stuck_count + 1, 0).astype(jnp.int32)
        step = es.step + 1
        terminated = (stuck_count >= self.stuck_limit).astype(jnp.float32)
        truncated = ((step >= self.max_steps) & (terminated == 0)).astype(jnp.float32)
        new = EnvState(car=car, offset=ci["p"], angle=ci["angle"], step=step, stuck_count=stuck_count)
        key = state.info["rng"]
        first = jnp.float32(0.0)
        if do_reset is not None:
            # A branch, also under vmap (cond_any): the fresh start is drawn only
            # in steps where some env restarts, then selected per env.
            def restart(new, key, metrics, terminated, truncated, first):
                key_r, start = self._draw_start(key)
                zeros = {k: jnp.zeros_like(v) for k, v in metrics.items()}
                z = jnp.zeros_like(terminated)
                return start, key_r, zeros, z, z, jnp.ones_like(first)

            keep = lambda *a: a  # noqa: E731
            new, key, metrics, terminated, truncated, first = cond_any(
                do_reset, restart, keep, new, key, metrics, terminated, truncated, first)
        if self.obs_type == "pixels":
            obs = self._push_frame(state.obs, new, do_reset)
        else:
            obs = self.state_observation(new)
        done = jnp.maximum(terminated, truncated)
        info = dict(state.info)  # keeps keys that wrappers (e.g. brax EpisodeWrapper) added
        info.update(first=first, terminated=terminated, truncated=truncated, rng=key)
        return state.replace(pipeline_state=new, obs=obs, reward=metrics["reward"], done=done,
                             metrics=metrics, info=info)


def _shift_in(r: render_lib.Renderer, stack, idx):
    """``stack`` [..., 84, 84, 12] with its oldest frame dropped and the colours of ``idx`` appended."""
    return jnp.concatenate([stack[..., 3:], r.colours(idx)], axis=-1)


@functools.lru_cache(maxsize=8)
def _stack_pusher(r: render_lib.Renderer):
    """``push(stack, idx, restart)``: :func:`_shift_in`, or the colours of ``idx``
    repeated four times where ``restart`` is set (a new episode's stack).

    A ``custom_vmap`` function: batched over envs it runs the plain shift for
    all envs when none restarts and the per-env select only in steps where one
    does (with 256 envs and 1000-step episodes, about one step in four),
    because computing both sides of the select for every pixel was the slow
    part. Nested ``vmap`` (e.g. seeds x envs) flattens the batch axes into one,
    so the same holds there. Same result as a per-env ``jnp.where``.
    """

    def restart_where(stack, idx, restart):
        sel = restart.reshape(restart.shape + (1,) * (stack.ndim - restart.ndim))
        older = jnp.where(sel, r.colours(idx, repeat=3), stack[..., 3:])
        return jnp.concatenate([older, r.colours(idx)], axis=-1)

    @jax.custom_batching.custom_vmap
    def push_batch(stack, idx, restart):  # a leading batch axis on all three
        return jax.lax.cond(jnp.any(restart), restart_where, lambda s, i, _: _shift_in(r, s, i),
                            stack, idx, restart)

    @push_batch.def_vmap
    def _push_batch_batched(axis_size, in_batched, *args):
        # Batched again (vmap of vmap): one batch of axis_size * inner envs.
        args = broadcast_unbatched(axis_size, in_batched, args)
        out = push_batch(*(x.reshape(-1, *x.shape[2:]) for x in args))
        return out.reshape(axis_size, -1, *out.shape[1:]), True

    @jax.custom_batching.custom_vmap
    def push(stack, idx, restart):
        return restart_where(stack, idx, restart)

    @push.def_vmap
    def _push_batched(axis_size, in_batched, *args):
        return push_batch(*broadcast_unbatched(axis_size, in_batched, args)), True

    return push


class AutoReset(brax_base.Wrapper):
    """Auto-reset with next-step semantics and fresh random starts.

    ``step(state, action)`` on a state with ``done == 1`` ignores the action
    and returns a fresh random reset (new start drawn from ``info["rng"]``,
    frame stack restarted, reward 0, done 0, zero metrics, ``first`` = 1); on
    ``done == 0`` it is the plain step. The final observation of every episode
    is therefore visible (for bootstrapping truncated episodes). Branch-free:
    for a DrivingEnv both the stepped and the reset car are computed and
    selected before rendering (one render per step); for any other env both
    full states are computed and tree-selected. Under ``vmap`` the pixel
    stack's restart select only runs in steps where some env restarts.
    """

    def step(self, state: brax_base.State, action) -> brax_base.State:
        """Plain step, or a fresh reset where ``state.done`` is set."""
        do_reset = state.done > 0
        if isinstance(self.env, DrivingEnv):
            return self.env._transition(state, action, do_reset)
        stepped = self.env.step(state, action)
        fresh = self.env.reset(state.info["rng"])
        return jax.tree_util.tree_map(lambda a, b: jnp.where(do_reset, a, b), fresh, stepped)


def make_env(name: str = "michigan", **kwargs) -> DrivingEnv:
    """Build a DrivingEnv by track name, validating names with clear errors.

    Args:
      name: track name (TRACK_NAMES); also accepted as ``track=``.
      **kwargs: DrivingEnv arguments (obs_type, view, max_steps, stuck_limit,
        params, width, wall_margin).

    Returns:
      The DrivingEnv.

    Raises:
      ValueError: unknown track / obs_type / view / keyword.
    """
    name = kwargs.pop("track", name)
    if name not in track_lib.TRACK_NAMES:
        raise ValueError(f"unknown track {name!r}; allowed: {', '.join(track_lib.TRACK_NAMES)}")
    allowed = ("obs_type", "view", "max_steps", "stuck_limit", "params", "width", "wall_margin")
    bad = sorted(set(kwargs) - set(allowed))
    if bad:
        raise ValueError(f"unknown make_env argument(s) {bad}; allowed: track, {', '.join(allowed)}")
    return DrivingEnv(track=name, **kwargs)

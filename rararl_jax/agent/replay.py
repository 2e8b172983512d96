"""Functional multi-agent replay: frames stored once, stacks and n-step targets at sample time.

Flashbax-style (a frozen state dataclass plus pure module-level ``init / add /
sample / can_sample`` taking a static :class:`Layout`; :func:`make_replay`
checks the sizes once and binds them). One buffer holds the steps of every actor; each agent samples
only its own steps (DESIGN.md Sec. 4, paper Alg. 1's RB_P / RB_A).

Layout: ``N`` envs, each a ring of ``L = capacity // N`` slots; every ``add``
writes the same slot ``pos`` of every env. Slot ``t`` holds the *latest single
frame* of obs_t plus the env step taken from obs_t:

* ``frame``: last frame of obs_t (dtype kept, uint8 for pixels).
* ``first``: obs_t is the first obs of its episode.
* ``action, reward, terminated, truncated``: of the step taken from obs_t.
* ``actor``: who acted (0 protagonist, 1 adversary, 2 random, -1 none: the
  env used next-step auto-reset, obs_t is an episode's final obs and this
  step only reset the env; its reward is 0 and its action ignored).

Sampling (agent g, slot t with actor_t == g): the span ends at the first
``d in 1..horizon`` such that the step from slot t+d-1 terminated/truncated
(then s' = slot t+d, the final obs) or actor_{t+d} == g (the next own
action). With sign = +1 for the protagonist and -1 for the adversary::

    ret      = sum_{j<d} gamma^j * sign * r_{t+j}
    discount = 0 if the span ended by termination else gamma^d
    done     = the span ended by termination (truncation bootstraps)

A slot is sampleable iff actor_t == g, it is at least ``horizon`` slots older
than the newest write (its whole span is written), its span ends within
``horizon`` steps, and its frame stack reads no overwritten/unwritten slot.
Stacks are clamped at the episode start (slots before a ``first`` slot read
the first frame). Transitions are drawn uniformly, with replacement.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple, Sequence

import flax
import jax
import jax.numpy as jnp
import numpy as np

PROTAGONIST = 0
ADVERSARY = 1


@flax.struct.dataclass
class ReplayState:
    """Replay contents; leading axes ``[N envs, L slots]``.

    Attributes:
      frames: [N, L, *frame_shape] frame_dtype, one frame per env step.
      action: int32 [N, L]. reward: float32 [N, L].
      terminated, truncated, first: bool [N, L]. actor: int8 [N, L].
      pos: int32 scalar, next slot to write (shared by all envs).
      count: int32 scalar, slots written per env, capped at L.
    """

    frames: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    actor: jax.Array
    first: jax.Array
    pos: jax.Array
    count: jax.Array


@flax.struct.dataclass
class Transition:
    """A batch of (multi-step) transitions for one agent.

    Attributes:
      obs: [B, *obs_shape] frame_dtype; obs_shape = frame_shape with the last
        axis times ``stack`` (frames concatenated oldest first).
      action: int32 [B], the agent's action in obs.
      ret: float32 [B], signed discounted reward sum over the span.
      discount: float32 [B], gamma^(t'-t), 0 if terminated within the span.
      next_obs: [B, *obs_shape], the stack at t' (next own step or final obs).
      done: bool [B], terminated within the span.
    """

    obs: jax.Array
    action: jax.Array
    ret: jax.Array
    discount: jax.Array
    next_obs: jax.Array
    done: jax.Array


class Replay(NamedTuple):
    """The pure functions of a replay built by :func:`make_replay`.

    Attributes:
      init: ``() -> ReplayState`` (zeros).
      add: ``(state, frame [N, *fs], action [N], reward [N], terminated [N],
        truncated [N], actor [N], first [N]) -> ReplayState``.
      sample: ``(state, key, agent) -> Transition`` of ``batch_size`` items.
      can_sample: ``(state, agent) -> bool scalar``, >= batch_size sampleable.
      num_sampleable: ``(state, agent) -> int32 scalar``.
      sampleable_mask: ``(state, agent) -> bool [N, L]``.
      obs_shape: shape of one stacked observation.
      layout: the static :class:`Layout` the functions are bound to.
    """

    init: Callable
    add: Callable
    sample: Callable
    can_sample: Callable
    num_sampleable: Callable
    sampleable_mask: Callable
    obs_shape: tuple
    layout: Any


def _roll(x: jax.Array, shift: int) -> jax.Array:
    """``y[:, t] = x[:, (t + shift) mod L]`` along the slot axis."""
    return jnp.roll(x, -shift, axis=1)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static sizes of a replay (checked once, by :func:`make_replay`).

    Attributes:
      num_envs: N, the leading axis of every ``add`` argument.
      slots: L = capacity // N, the per-env ring length.
      frame_shape, frame_dtype: one stored frame.
      stack: frames per observation. horizon: longest span t' - t.
      gamma: discount. batch_size: transitions per ``sample``.
    """

    num_envs: int
    slots: int
    frame_shape: tuple
    frame_dtype: Any
    stack: int
    horizon: int
    gamma: float
    batch_size: int

    @property
    def obs_shape(self) -> tuple:
        """Shape of one stacked observation (frames concatenated on the last axis)."""
        return self.frame_shape[:-1] + (self.frame_shape[-1] * self.stack,)


def init(layout: Layout) -> ReplayState:
    """Empty replay (zeros, actor -1, pos = count = 0)."""
    z = lambda dt: jnp.zeros((layout.num_envs, layout.slots), dt)  # noqa: E731
    return ReplayState(
        frames=jnp.zeros((layout.num_envs, layout.slots) + layout.frame_shape, layout.frame_dtype),
        action=z(jnp.int32), reward=z(jnp.float32), terminated=z(jnp.bool_),
        truncated=z(jnp.bool_), actor=jnp.full((layout.num_envs, layout.slots), -1, jnp.int8),
        first=z(jnp.bool_), pos=jnp.zeros((), jnp.int32), count=jnp.zeros((), jnp.int32))


def add(layout: Layout, state: ReplayState, frame, action, reward, terminated, truncated, actor,
        first) -> ReplayState:
    """Write slot ``pos`` of every env (see the module docstring for semantics).

    Args:
      layout: the replay's :class:`Layout`.
      state: current :class:`ReplayState`.
      frame: [N, *frame_shape] frame_dtype, latest frame of obs_t.
      action: int [N]; reward: float [N]; terminated, truncated: bool [N]
        of the env step taken from obs_t.
      actor: int [N] who acted (0, 1, 2, or -1 for an auto-reset step).
      first: bool [N], obs_t starts an episode.

    Returns:
      The new state (pos advanced, count capped at L).

    Raises:
      ValueError at trace time on a wrong frame dtype/shape or a wrong
      leading axis.
    """
    n, L = layout.num_envs, layout.slots
    if frame.shape != (n,) + layout.frame_shape or frame.dtype != layout.frame_dtype:
        raise ValueError(f"replay.add: frame must be {layout.frame_dtype} {(n,) + layout.frame_shape}, "
                         f"got {frame.dtype} {frame.shape}")
    for name, v in (("action", action), ("reward", reward), ("terminated", terminated),
                    ("truncated", truncated), ("actor", actor), ("first", first)):
        if jnp.shape(v) != (n,):
            raise ValueError(f"replay.add: {name} must have shape {(n,)}, got {jnp.shape(v)}")
    p = state.pos
    # dynamic_update_slice along the slot axis: in place inside scan/donation
    put = lambda buf, v: jax.lax.dynamic_update_index_in_dim(  # noqa: E731
        buf, jnp.asarray(v).astype(buf.dtype), p, axis=1)
    return state.replace(
        frames=put(state.frames, frame), action=put(state.action, action),
        reward=put(state.reward, reward), terminated=put(state.terminated, terminated),
        truncated=put(state.truncated, truncated), actor=put(state.actor, actor),
        first=put(state.first, first), pos=(p + 1) % L,
        count=jnp.minimum(state.count + 1, L))


def _age(layout: Layout, state: ReplayState) -> jax.Array:
    """[L] int32, 0 for the newest slot."""
    return (state.pos - 1 - jnp.arange(layout.slots, dtype=jnp.int32)) % layout.slots


def sampleable_mask(layout: Layout, state: ReplayState, agent) -> jax.Array:
    """bool [N, L]: slots ``agent`` (int, traced ok) may sample now."""
    agent = jnp.asarray(agent, jnp.int32)
    own = state.actor.astype(jnp.int32) == agent  # [N, L]
    ended = state.terminated | state.truncated
    found = jnp.zeros_like(own)
    for d in range(1, layout.horizon + 1):  # span ends at some d <= H
        found = found | _roll(ended, d - 1) | _roll(own, d)
    age = _age(layout, state)[None, :]
    ok = own & found & (age >= layout.horizon) & (age < state.count)
    reading = jnp.ones_like(own)  # slot t-o is still read (no `first` in t-o+1..t)
    for o in range(1, layout.stack):
        reading = reading & ~_roll(state.first, -(o - 1))
        ok = ok & (~reading | (age + o < state.count))
    return ok


def num_sampleable(layout: Layout, state: ReplayState, agent) -> jax.Array:
    """int32 scalar: number of sampleable slots of ``agent``."""
    return jnp.sum(sampleable_mask(layout, state, agent), dtype=jnp.int32)


def can_sample(layout: Layout, state: ReplayState, agent) -> jax.Array:
    """bool scalar: at least ``batch_size`` sampleable slots of ``agent``."""
    return num_sampleable(layout, state, agent) >= layout.batch_size


def _stack(layout: Layout, state: ReplayState, env, slot) -> jax.Array:
    """Stacked obs at ring slots ``slot`` [B] of envs ``env`` [B]."""
    S, L, fs = layout.stack, layout.slots, layout.frame_shape
    back = (slot[:, None] - jnp.arange(S)[None, :]) % L  # [B, S], offsets 0..S-1
    fb = state.first[env[:, None], back]  # [B, S]
    f = jnp.where(jnp.any(fb, axis=1), jnp.argmax(fb, axis=1), S)  # distance to first
    offs = jnp.minimum(jnp.arange(S - 1, -1, -1)[None, :], f[:, None])  # oldest first
    fr = state.frames[env[:, None], (slot[:, None] - offs) % L]  # [B, S, *fs]
    fr = jnp.moveaxis(fr, 1, -2)  # [B, *fs[:-1], S, fs[-1]]
    return fr.reshape(fr.shape[:-2] + (S * fs[-1],))


def _span(layout: Layout, state: ReplayState, env, slot, agent):
    """``(ret, discount, done, d_end)`` [B] of the spans starting at ``slot`` (module docstring)."""
    H, L, gamma = layout.horizon, layout.slots, layout.gamma
    win = (slot[:, None] + jnp.arange(H + 1)[None, :]) % L  # [B, H+1], d = 0..H
    e = env[:, None]
    r_w, term_w = state.reward[e, win], state.terminated[e, win]
    end_w = term_w | state.truncated[e, win]
    own_w = state.actor[e, win].astype(jnp.int32) == agent
    d_idx = jnp.arange(1, H + 1)[None, :]
    stop = end_w[:, :-1] | own_w[:, 1:]  # [B, H], stop at d = 1..H
    d_end = jnp.where(jnp.any(stop, axis=1), jnp.argmax(stop, axis=1) + 1, H)  # [B]
    in_span = d_idx <= d_end[:, None]  # step t+d-1 is in the span
    sign = jnp.where(agent == ADVERSARY, -1.0, 1.0)
    powers = gamma ** jnp.arange(H, dtype=jnp.float32)
    ret = sign * jnp.sum(jnp.where(in_span, r_w[:, :-1] * powers[None, :], 0.0), axis=1)
    done = jnp.any(in_span & term_w[:, :-1], axis=1)
    discount = jnp.where(done, 0.0, jnp.float32(gamma) ** d_end.astype(jnp.float32))
    return ret.astype(jnp.float32), discount.astype(jnp.float32), done, d_end


def sample(layout: Layout, state: ReplayState, key: jax.Array, agent) -> Transition:
    """Draw ``batch_size`` transitions of ``agent`` uniformly, with replacement.

    Args:
      layout: the replay's :class:`Layout`.
      state: :class:`ReplayState`.
      key: typed PRNG key.
      agent: 0 (protagonist, ret = +r) or 1 (adversary, ret = -r); traced ok.

    Returns:
      :class:`Transition` with leading axis ``batch_size``. If nothing is
      sampleable the content is arbitrary: guard with ``can_sample``.
    """
    n, L = layout.num_envs, layout.slots
    agent = jnp.asarray(agent, jnp.int32)
    mask = sampleable_mask(layout, state, agent).reshape(-1)
    c = jnp.cumsum(mask.astype(jnp.int32))
    u = jax.random.randint(key, (layout.batch_size,), 0, jnp.maximum(c[-1], 1))
    flat = jnp.minimum(jnp.searchsorted(c, u, side="right"), n * L - 1)
    env, slot = flat // L, flat % L
    ret, discount, done, d_end = _span(layout, state, env, slot, agent)
    return Transition(
        obs=_stack(layout, state, env, slot), action=state.action[env, slot], ret=ret,
        discount=discount, next_obs=_stack(layout, state, env, (slot + d_end) % L), done=done)


def _check(num_envs, capacity, frame_shape, frame_dtype, stack, horizon, gamma, batch_size) -> Layout:
    """The :class:`Layout` of :func:`make_replay`'s arguments; ValueError naming a bad one."""
    for name, v in (("num_envs", num_envs), ("capacity", capacity), ("stack", stack),
                    ("horizon", horizon), ("batch_size", batch_size)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"make_replay: {name} must be a positive int, got {v!r}")
    frame_shape = tuple(frame_shape)
    if not frame_shape or not all(isinstance(s, (int, np.integer)) and s > 0 for s in frame_shape):
        raise ValueError(f"make_replay: frame_shape must be positive ints, got {frame_shape!r}")
    try:
        frame_dtype = jnp.dtype(frame_dtype)
    except TypeError as e:
        raise ValueError(f"make_replay: frame_dtype {frame_dtype!r} is not a dtype") from e
    if not (isinstance(gamma, (int, float)) and 0.0 <= gamma <= 1.0):
        raise ValueError(f"make_replay: gamma must be a float in [0, 1], got {gamma!r}")
    slots = int(capacity) // int(num_envs)
    if slots < horizon + stack + 1:
        raise ValueError(
            f"make_replay: capacity // num_envs = {slots} slots per env must exceed "
            f"horizon + stack = {horizon + stack}")
    return Layout(int(num_envs), slots, frame_shape, frame_dtype, int(stack), int(horizon),
                  gamma, int(batch_size))


def make_replay(
    num_envs: int,
    capacity: int,
    frame_shape: Sequence[int],
    frame_dtype,
    stack: int,
    horizon: int,
    gamma: float,
    batch_size: int,
) -> Replay:
    """Build a replay; Python arguments are checked here, once.

    Args:
      num_envs: N parallel envs (leading axis of every ``add`` argument).
      capacity: total steps held across envs; per-env ring L = capacity // N.
      frame_shape: shape of one frame, e.g. (84, 84, 3) or (D,).
      frame_dtype: dtype frames are stored in (uint8 for pixels).
      stack: frames per observation (4 for pixels, 1 for states).
      horizon: max t' - t of a span (trainer: m + n + 1 or so).
      gamma: discount in [0, 1].
      batch_size: transitions per ``sample``.

    Returns:
      A :class:`Replay`: the module's functions bound to the checked :class:`Layout`.

    Raises:
      ValueError: naming the bad argument.
    """
    layout = _check(num_envs, capacity, frame_shape, frame_dtype, stack, horizon, gamma, batch_size)
    bind = lambda f: functools.partial(f, layout)  # noqa: E731
    return Replay(init=bind(init), add=bind(add), sample=bind(sample), can_sample=bind(can_sample),
                  num_sampleable=bind(num_sampleable), sampleable_mask=bind(sampleable_mask),
                  obs_shape=layout.obs_shape, layout=layout)

"""Functional replay, one per learning agent: frames stored once, each agent's transitions indexed.

Flashbax-style: frozen state dataclasses plus pure module-level ``init / add /
sample / can_sample / num_held`` taking a static :class:`Layout`;
:func:`make_replay` checks the sizes once and binds them. Each learning agent
has its own buffer of ``capacity`` transitions, as each DQN of the paper has
its own RB_P / RB_A (DESIGN.md Sec. 4, Alg. 1); the frames behind them are
stored once, in one ring shared by all agents.

Two parts:

* **Frame ring** (shared): ``N`` envs, each a ring of ``F`` slots; every
  :func:`add` writes slot ``t mod F`` of every env, where ``t`` is the number of
  steps added so far (the *absolute slot*). Slot ``t`` holds the newest frame
  of obs_t and whether obs_t starts an episode (``first``). Stacks are gathered
  at sample time, clamped at the episode start (slots before a ``first`` slot
  read the first frame).
* **Span rings** (one per learning agent, leading axis ``[A]``): the agent's
  *completed* transitions, oldest dropped first: env, absolute slot t of obs,
  span d = t' - t, action, signed n-step return, discount and done. A
  transition is opened when the agent acts at t (``actor_t == g``), collects
  every step's reward until it ends, and is written when it ends: at the
  agent's next own step t' (s' = obs_t') or at the episode's end (the
  auto-reset step, actor -1, whose obs is the final obs). With sign = +1 for
  the protagonist and -1 for the adversary::

      ret      = sum_{j<d} gamma^j * sign * r_{t+j}
      discount = 0 if the episode terminated within the span else gamma^d
      done     = terminated within the span (truncation bootstraps)

  Spans longer than ``horizon`` are never written (under Xi they cannot occur).

Sampling draws ``batch_size`` of an agent's *held* transitions uniformly, with
replacement, in O(batch): the held ones are the newest entries of its ring
whose frames are all still in the frame ring (a suffix of the ring, found by a
binary search on the close slot t + d). With a frame ring as long as
:func:`frames_needed` says, that is every entry of a full ring; a shorter
(capped) frame ring holds fewer, and never reads an overwritten frame.

Inputs of :func:`add` (one :class:`Step`, arrays [N]): the ``actor`` of the
step (0 protagonist, 1 adversary, 2 random, -1 none: the env used next-step
auto-reset, obs_t is an episode's final obs and this step only reset the env;
its reward is 0 and its action ignored).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple, Sequence

import flax
import jax
import jax.numpy as jnp
import numpy as np

PROTAGONIST = 0
ADVERSARY = 1
NO_ACTOR = -1


@flax.struct.dataclass
class Step:
    """One env step of every env, as :func:`add` stores it (arrays [N]).

    Attributes:
      frame: [N, *frame_shape] frame_dtype, newest frame of obs_t.
      first: bool [N], obs_t starts an episode.
      action: int [N], the action taken from obs_t. reward: float [N].
      terminated, truncated: bool [N], of the step taken from obs_t.
      actor: int [N], who acted (0, 1, 2, or -1 for an auto-reset step).
    """

    frame: jax.Array
    first: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    actor: jax.Array


@flax.struct.dataclass
class Spans:
    """The learning agents' transitions; leading axis ``[A]`` (agents in ``Layout.agents`` order).

    Attributes:
      env, slot, span: int32 [A, C]: env, absolute slot t of obs, d = t' - t.
      action: int32 [A, C]. ret, discount: float32 [A, C]. done: bool [A, C].
      pos, count: int32 [A], next entry to write and entries written (capped at C).
      open: bool [A, N], the env has an open span of the agent.
      open_slot, open_action: int32 [A, N]; open_ret, open_discount (gamma^d so
        far): float32 [A, N]; open_done: bool [A, N], of the open spans.
    """

    env: jax.Array
    slot: jax.Array
    span: jax.Array
    action: jax.Array
    ret: jax.Array
    discount: jax.Array
    done: jax.Array
    pos: jax.Array
    count: jax.Array
    open: jax.Array
    open_slot: jax.Array
    open_action: jax.Array
    open_ret: jax.Array
    open_discount: jax.Array
    open_done: jax.Array


@flax.struct.dataclass
class ReplayState:
    """Replay contents.

    Attributes:
      frames: [N, F, *frame_shape] frame_dtype, one frame per env step.
      first: bool [N, F].
      step: int32 scalar, steps added (the absolute slot of the next write).
      spans: :class:`Spans` of the learning agents.
    """

    frames: jax.Array
    first: jax.Array
    step: jax.Array
    spans: Spans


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


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static sizes of a replay (checked once, by :func:`make_replay`).

    Attributes:
      num_envs: N, the leading axis of every :class:`Step` field.
      frame_slots: F, the frame ring's length per env.
      capacity: C, transitions held per learning agent.
      agents: actor ids of the learning agents (one span ring each, in this order).
      frame_shape, frame_dtype: one stored frame.
      stack: frames per observation. horizon: longest span t' - t written.
      gamma: discount. batch_size: transitions per :func:`sample`.
    """

    num_envs: int
    frame_slots: int
    capacity: int
    agents: tuple[int, ...]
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

    def index(self, agent: int) -> int:
        """Position of actor id ``agent`` on the :class:`Spans` axis (ValueError if it has no ring)."""
        if agent not in self.agents:
            raise ValueError(f"replay: actor {agent} has no transitions here; learning agents: {self.agents}")
        return self.agents.index(agent)


def frames_needed(capacity: int, own_share: float, num_envs: int, horizon: int, stack: int,
                  slack: float = 0.02) -> int:
    """Frame-ring slots per env that hold an agent's whole ring of ``capacity`` transitions.

    An agent that acts in a share ``own_share`` of the steps writes about
    ``num_envs * own_share`` transitions per step, so its oldest one is
    ``capacity / (num_envs * own_share)`` steps old; ``slack`` covers the
    auto-reset steps, in which nobody acts (2%: episodes of 50 steps or more),
    and ``horizon + stack + 1`` the newest span and the oldest stack.
    """
    return int(math.ceil(capacity / (num_envs * own_share) * (1.0 + slack))) + horizon + stack + 1


def init(layout: Layout) -> ReplayState:
    """Empty replay (zeros, no open spans, step 0)."""
    n, a, c = layout.num_envs, len(layout.agents), layout.capacity
    zi = lambda *s: jnp.zeros(s, jnp.int32)  # noqa: E731
    zf = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
    zb = lambda *s: jnp.zeros(s, jnp.bool_)  # noqa: E731
    spans = Spans(env=zi(a, c), slot=zi(a, c), span=zi(a, c), action=zi(a, c), ret=zf(a, c),
                  discount=zf(a, c), done=zb(a, c), pos=zi(a), count=zi(a), open=zb(a, n),
                  open_slot=zi(a, n), open_action=zi(a, n), open_ret=zf(a, n), open_discount=zf(a, n),
                  open_done=zb(a, n))
    return ReplayState(
        frames=jnp.zeros((n, layout.frame_slots) + layout.frame_shape, layout.frame_dtype),
        first=zb(n, layout.frame_slots), step=jnp.zeros((), jnp.int32), spans=spans)


def _check_step(layout: Layout, step: Step) -> None:
    n = layout.num_envs
    frame = step.frame
    if frame.shape != (n,) + layout.frame_shape or frame.dtype != layout.frame_dtype:
        raise ValueError(f"replay.add: frame must be {layout.frame_dtype} {(n,) + layout.frame_shape}, "
                         f"got {frame.dtype} {frame.shape}")
    for f in dataclasses.fields(Step)[1:]:
        if jnp.shape(getattr(step, f.name)) != (n,):
            raise ValueError(f"replay.add: {f.name} must have shape {(n,)}, got {jnp.shape(getattr(step, f.name))}")


def _advance(layout: Layout, sp: Spans, agent: jax.Array, step: Step, t: jax.Array) -> Spans:
    """One agent's span ring after step ``t`` (no agent axis: ``sp`` fields are [C] / [N])."""
    n, c = layout.num_envs, layout.capacity
    actor = jnp.asarray(step.actor, jnp.int32)
    own = actor == agent
    close = sp.open & (own | (actor == NO_ACTOR))  # the next own obs, or the final obs, is at slot t
    span = t - sp.open_slot
    keep = close & (span <= layout.horizon)
    rank = jnp.cumsum(keep.astype(jnp.int32)) - 1
    idx = jnp.where(keep, (sp.pos + rank) % c, c)  # index c: dropped
    put = lambda buf, v: buf.at[idx].set(jnp.asarray(v).astype(buf.dtype), mode="drop")  # noqa: E731
    written = jnp.sum(keep, dtype=jnp.int32)
    sp = sp.replace(
        env=put(sp.env, jnp.arange(n)), slot=put(sp.slot, sp.open_slot), span=put(sp.span, span),
        action=put(sp.action, sp.open_action), ret=put(sp.ret, sp.open_ret),
        discount=put(sp.discount, jnp.where(sp.open_done, 0.0, sp.open_discount)),
        done=put(sp.done, sp.open_done), pos=(sp.pos + written) % c,
        count=jnp.minimum(sp.count + written, c))
    # a new span opens where the agent acts; then every open span takes this step's reward
    is_open = (sp.open & ~close) | own
    sign = jnp.where(agent == ADVERSARY, -1.0, 1.0)
    ret = jnp.where(own, 0.0, sp.open_ret)
    disc = jnp.where(own, 1.0, sp.open_discount)
    done = jnp.where(own, False, sp.open_done)
    reward = jnp.asarray(step.reward, jnp.float32)
    return sp.replace(
        open=is_open, open_slot=jnp.where(own, t, sp.open_slot),
        open_action=jnp.where(own, jnp.asarray(step.action, jnp.int32), sp.open_action),
        open_ret=jnp.where(is_open, ret + disc * sign * reward, ret),
        open_discount=jnp.where(is_open, disc * jnp.float32(layout.gamma), disc),
        open_done=done | (is_open & jnp.asarray(step.terminated, bool)))


def add(layout: Layout, state: ReplayState, step: Step) -> ReplayState:
    """Store one step of every env (module docstring): its frame, and each agent's spans.

    Args:
      layout: the replay's :class:`Layout`.
      state: current :class:`ReplayState`.
      step: the :class:`Step` taken from obs_t in every env.

    Returns:
      The new state (``step`` advanced by one).

    Raises:
      ValueError at trace time on a wrong frame dtype/shape or a wrong leading axis.
    """
    _check_step(layout, step)
    t = state.step
    p = t % layout.frame_slots
    put = lambda buf, v: jax.lax.dynamic_update_index_in_dim(  # noqa: E731 (in place inside scan)
        buf, jnp.asarray(v).astype(buf.dtype), p, axis=1)
    agents = jnp.asarray(layout.agents, jnp.int32)
    spans = jax.vmap(lambda sp, g: _advance(layout, sp, g, step, t))(state.spans, agents)
    return ReplayState(frames=put(state.frames, step.frame), first=put(state.first, step.first),
                       step=t + 1, spans=spans)


def _agent(layout: Layout, state: ReplayState, agent: int) -> Spans:
    i = layout.index(agent)
    return jax.tree.map(lambda x: x[i], state.spans)


def _held(layout: Layout, sp: Spans, step: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(held, start)``: how many of the newest entries read only live frames, and the oldest's index.

    Entries lie in the ring in the order their spans closed (t + d non-decreasing). The frame ring
    holds absolute slots ``step - F .. step - 1``; an entry that closed at ``t + d >= threshold``
    has ``t - (stack - 1) >= step - F`` since ``d <= horizon``.
    """
    c = layout.capacity
    threshold = step - layout.frame_slots + layout.stack - 1 + layout.horizon
    oldest = sp.pos - sp.count
    lo, hi = jnp.zeros((), jnp.int32), sp.count  # first entry (0 = oldest) that closed >= threshold
    for _ in range(max(1, int(c).bit_length())):
        mid = (lo + hi) // 2
        i = (oldest + mid) % c
        live = sp.slot[i] + sp.span[i] >= threshold
        active = lo < hi
        hi = jnp.where(active & live, mid, hi)
        lo = jnp.where(active & ~live, mid + 1, lo)
    return sp.count - lo, (oldest + lo) % c


def num_held(layout: Layout, state: ReplayState, agent: int) -> jax.Array:
    """int32 scalar: transitions of ``agent`` (a learning actor id, static) that :func:`sample` draws from."""
    return _held(layout, _agent(layout, state, agent), state.step)[0]


def can_sample(layout: Layout, state: ReplayState, agent: int) -> jax.Array:
    """bool scalar: ``agent`` holds at least ``batch_size`` transitions."""
    return num_held(layout, state, agent) >= layout.batch_size


def _stack(layout: Layout, state: ReplayState, env, slot) -> jax.Array:
    """Stacked obs at absolute slots ``slot`` [B] of envs ``env`` [B], clamped at the episode start."""
    S, F, fs = layout.stack, layout.frame_slots, layout.frame_shape
    if S == 1:
        return state.frames[env, slot % F]
    back = (slot[:, None] - jnp.arange(S)[None, :]) % F  # [B, S], offsets 0..S-1
    fb = state.first[env[:, None], back]  # [B, S]
    f = jnp.where(jnp.any(fb, axis=1), jnp.argmax(fb, axis=1), S)  # distance to the first obs
    offs = jnp.minimum(jnp.arange(S - 1, -1, -1)[None, :], f[:, None])  # oldest first
    fr = state.frames[env[:, None], (slot[:, None] - offs) % F]  # [B, S, *fs]
    fr = jnp.moveaxis(fr, 1, -2)  # [B, *fs[:-1], S, fs[-1]]
    return fr.reshape(fr.shape[:-2] + (S * fs[-1],))


def sample(layout: Layout, state: ReplayState, key: jax.Array, agent: int) -> Transition:
    """Draw ``batch_size`` held transitions of ``agent`` uniformly, with replacement, in O(batch).

    Args:
      layout: the replay's :class:`Layout`.
      state: :class:`ReplayState`.
      key: typed PRNG key.
      agent: a learning actor id (static): 0 (protagonist, ret = +r) or 1 (adversary, ret = -r).

    Returns:
      :class:`Transition` with leading axis ``batch_size``. If nothing is
      held the content is arbitrary: guard with :func:`can_sample`.
    """
    sp = _agent(layout, state, agent)
    held, start = _held(layout, sp, state.step)
    u = jax.random.randint(key, (layout.batch_size,), 0, jnp.maximum(held, 1))
    i = (start + u) % layout.capacity
    env, slot = sp.env[i], sp.slot[i]
    return Transition(obs=_stack(layout, state, env, slot), action=sp.action[i], ret=sp.ret[i],
                      discount=sp.discount[i], next_obs=_stack(layout, state, env, slot + sp.span[i]),
                      done=sp.done[i])


def _positive_int(name: str, v: Any) -> int:
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
        raise ValueError(f"make_replay: {name} must be a positive int, got {v!r}")
    return int(v)


def _check(num_envs, frame_slots, capacity, agents, frame_shape, frame_dtype, stack, horizon, gamma,
           batch_size) -> Layout:
    """The :class:`Layout` of :func:`make_replay`'s arguments; ValueError naming a bad one."""
    ints = {name: _positive_int(name, v) for name, v in (
        ("num_envs", num_envs), ("frame_slots", frame_slots), ("capacity", capacity), ("stack", stack),
        ("horizon", horizon), ("batch_size", batch_size))}
    agents = tuple(agents)
    if not agents or len(set(agents)) != len(agents) or not all(a in (PROTAGONIST, ADVERSARY) for a in agents):
        raise ValueError(f"make_replay: agents must be distinct learning actor ids (0, 1), got {agents!r}")
    frame_shape = tuple(frame_shape)
    if not frame_shape or not all(isinstance(s, (int, np.integer)) and s > 0 for s in frame_shape):
        raise ValueError(f"make_replay: frame_shape must be positive ints, got {frame_shape!r}")
    try:
        frame_dtype = jnp.dtype(frame_dtype)
    except TypeError as e:
        raise ValueError(f"make_replay: frame_dtype {frame_dtype!r} is not a dtype") from e
    if not (isinstance(gamma, (int, float)) and 0.0 <= gamma <= 1.0):
        raise ValueError(f"make_replay: gamma must be a float in [0, 1], got {gamma!r}")
    if ints["frame_slots"] < horizon + stack + 1:
        raise ValueError(f"make_replay: frame_slots = {frame_slots} per env must exceed horizon + stack = "
                         f"{horizon + stack}")
    return Layout(ints["num_envs"], ints["frame_slots"], ints["capacity"], tuple(int(a) for a in agents),
                  frame_shape, frame_dtype, ints["stack"], ints["horizon"], float(gamma), ints["batch_size"])


class Replay(NamedTuple):
    """The pure functions of a replay built by :func:`make_replay`, bound to its :class:`Layout`.

    Attributes:
      init: ``() -> ReplayState`` (empty).
      add: ``(state, Step) -> ReplayState``.
      sample: ``(state, key, agent) -> Transition`` of ``batch_size`` items.
      can_sample: ``(state, agent) -> bool scalar``, >= batch_size held.
      num_held: ``(state, agent) -> int32 scalar``.
      obs_shape: shape of one stacked observation.
      layout: the static :class:`Layout`.
    """

    init: Callable
    add: Callable
    sample: Callable
    can_sample: Callable
    num_held: Callable
    obs_shape: tuple
    layout: Layout


def make_replay(
    num_envs: int,
    frame_slots: int,
    capacity: int,
    agents: Sequence[int],
    frame_shape: Sequence[int],
    frame_dtype,
    stack: int,
    horizon: int,
    gamma: float,
    batch_size: int,
) -> Replay:
    """Build a replay; Python arguments are checked here, once.

    Args:
      num_envs: N parallel envs (leading axis of every :class:`Step` field).
      frame_slots: F, frame-ring length per env (:func:`frames_needed` for a full ring).
      capacity: C, transitions held per learning agent.
      agents: actor ids of the learning agents, e.g. ``(0, 1)``.
      frame_shape: shape of one frame, e.g. (84, 84, 3) or (D,).
      frame_dtype: dtype frames are stored in (uint8 for pixels).
      stack: frames per observation (4 for pixels, 1 for states).
      horizon: longest span t' - t kept (the trainer passes m + n + 1).
      gamma: discount in [0, 1].
      batch_size: transitions per ``sample``.

    Returns:
      A :class:`Replay`.

    Raises:
      ValueError: naming the bad argument.
    """
    layout = _check(num_envs, frame_slots, capacity, agents, frame_shape, frame_dtype, stack, horizon, gamma,
                    batch_size)
    bind = lambda f: functools.partial(f, layout)  # noqa: E731
    return Replay(init=bind(init), add=bind(add), sample=bind(sample), can_sample=bind(can_sample),
                  num_held=bind(num_held), obs_shape=layout.obs_shape, layout=layout)

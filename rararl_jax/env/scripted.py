"""Scripted policies usable inside jit: a limit driver, a wall-seeking perturber, random.

All share the signature ``policy(key, env_state, env) -> int32 action`` with
``env_state`` the :class:`~rararl_jax.env.driving.EnvState` of one env (vmap
over keys and states for batches) and ``env`` the (static) DrivingEnv.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rararl_jax.env import car as car_lib
from rararl_jax.env import track as track_lib

# Distances ahead (m) where the driver checks the curvature for its speed.
_SPEED_LOOKAHEAD = np.arange(0.0, 400.0, 5.0, dtype=np.float32)
# (+1, 0, -1): the steer target of action columns 0-2 and the throttle of rows 0-2 (car.ACTION_TABLE).
_SIGNS = np.array([1.0, 0.0, -1.0], np.float32)  # NumPy: importing starts no JAX backend

#: The scripted limit driver's default pace (share of the nominal limit speed in turns).
LIMIT_PACE = 0.96


def _action(steer_col, throttle_row):
    """Action index from steer column (0 left, 1 straight, 2 right) and throttle row
    (0 accel, 1 none, 2 brake)."""
    return (3 * throttle_row + steer_col).astype(jnp.int32)


def _sigma(params, offset, speed, slip, angle, preview_time, road_curvature):
    """Predicted lateral offset: ``preview_time`` of travel along the heading, what
    the slide adds before spare grip removes it (``slip_tau``), and how far the
    road bends away meanwhile (``road_curvature`` over the previewed distance)."""
    ahead = preview_time * speed
    return (offset + ahead * jnp.sin(angle) + params.slip_tau * slip * jnp.cos(angle)
            - 0.5 * road_curvature * ahead**2)


def target_speed(env, env_state, pace: float, brake_frac: float = 0.9):
    """The driver's speed target (m/s): the braking envelope of the curves ahead.

    ``v_turn(d) = pace * sqrt(grip / |k(s + d)|)`` is ``pace`` times the
    fastest a turn at distance ``d`` can be taken with the nominal grip; the
    target is the lowest ``sqrt(v_turn(d)^2 + 2 b d)`` over the next 400 m,
    with ``b = brake_frac * pace^2 * brake`` the deceleration planned for.
    """
    p, car = env.params, env_state.car
    k = jnp.abs(track_lib.curvature_at(env.track, car.s + _SPEED_LOOKAHEAD))
    share = pace**2  # of the grip
    v_turn2 = share * p.grip / jnp.maximum(k, 1e-6)
    decel = brake_frac * share * p.brake
    # One control step of latency: the braking starts a step's travel later.
    room = jnp.maximum(_SPEED_LOOKAHEAD - car.speed * p.dt, 0.0)
    return jnp.minimum(p.max_speed, jnp.sqrt(jnp.min(v_turn2 + 2.0 * decel * room)))


def scripted_driver(key, env_state, env, pace: float = LIMIT_PACE, brake_frac: float = 0.9,
                    preview_time: float = 0.3, settle_time: float = 0.5):
    """A limit driver: braking points from the curves ahead, centreline tracking.

    Speed: :func:`target_speed`, ``pace`` times the limit speed of the
    *nominal* grip (the episode's actual grip is unknown to it): accelerate
    below the target, brake above it, coast near it. ``pace`` is the
    aggressiveness knob: 1.0 takes every turn at the nominal limit speed, 0.8
    at 80% of it (64% of the grip).
    Steering (sliding-surface control): ``sigma = p + preview_time * v_lat`` is
    the lateral offset predicted ``preview_time`` seconds ahead (``v_lat`` the
    velocity across the road, slide included). Of the three steer targets it
    picks the one whose predicted next ``sigma`` (one step of the car's
    dynamics with the nominal grip, the chosen throttle and the road's
    curvature) is closest to ``sigma * exp(-dt / settle_time)``.

    It reads the track itself (curvature every 5 m over the next 400 m);
    :func:`observed_driver` is the same driver reading only the state observation.

    Args:
      key: unused (the driver is deterministic); kept for the common signature.
      env_state: EnvState of one env.
      env: the DrivingEnv.
      pace: share of the nominal limit speed in turns (``pace^2`` of the grip,
        also used when planning braking).
      brake_frac: share of that braking force assumed when planning braking points.
      preview_time: seconds of travel over which the offset is predicted.
      settle_time: time constant (s) with which the predicted offset is steered to 0.

    Returns:
      int32 action in [0, 9).
    """
    del key
    t, car = env.track, env_state.car
    v = car.speed
    k_here = track_lib.curvature_at(t, car.s)
    return _limit_action(env.params, car, env_state.angle, env_state.offset,
                         target_speed(env, env_state, pace, brake_frac),
                         k_here, track_lib.curvature_at(t, car.s + v * env.params.dt),
                         track_lib.curvature_at(t, car.s + 0.5 * preview_time * v), preview_time, settle_time)


def _limit_action(p, car, angle, offset, v_target, k_here, k_next, k_turn_in, preview_time, settle_time):
    """The limit driver's action from the car's motion, its speed target and the road's
    curvature here, one step ahead (``k_next``) and half a preview ahead (``k_turn_in``)."""
    v = car.speed
    # Friction circle (nominal grip): throttle only where the turn leaves room
    # for it (pulsed at the limit: one step may ask for 10% more), brake on the
    # straight before a turn, or in it only when far too fast.
    lat = v**2 * jnp.abs(k_next) + jnp.abs(car.slip) / p.slip_tau
    can_accel = jnp.hypot(p.accel, lat) <= 1.1 * p.grip
    can_brake = (jnp.hypot(p.brake, lat) <= p.grip) | (v > v_target + 3.0)
    row = jnp.where((v < v_target - 0.5) & can_accel, 0, jnp.where((v > v_target) & can_brake, 2, 1))
    throttle = jnp.asarray(_SIGNS)[row]

    # Turn-in: how much more the road bends half a preview ahead (1.5x, to steer in early).
    k_ahead = 1.5 * (k_turn_in - k_here)
    sigma = _sigma(p, offset, v, car.slip, angle, preview_time, k_ahead)
    nxt = car_lib.dynamics(p, car, _SIGNS, throttle, grip=p.grip)
    angle_next = angle + nxt["dheading"] - k_here * v * p.dt
    v_lat = _across_road(v, car.slip, angle)
    v_lat_next = _across_road(nxt["speed"], nxt["slip"], angle_next)
    p_next = offset + 0.5 * p.dt * (v_lat + v_lat_next)
    sigma_next = _sigma(p, p_next, nxt["speed"], nxt["slip"], angle_next, preview_time, k_ahead)
    steer_col = jnp.argmin(jnp.abs(sigma_next - sigma * jnp.exp(-p.dt / settle_time)))
    return _action(steer_col, row)


def observed_driver(key, env_state, env, pace: float = LIMIT_PACE, brake_frac: float = 0.9,
                    preview_time: float = 0.3, settle_time: float = 0.5, lookahead: float = 400.0,
                    reads_patch: bool = False):
    """:func:`scripted_driver` that sees only the state observation (no track data).

    It decodes :meth:`~rararl_jax.env.driving.DrivingEnv.state_observation`
    (speed, angle, offset, steering, slide, yaw rate, the curvature here and
    the sharpest curvature on each 25 m stretch of the look-ahead) with the
    physics constants a driver knows (nominal grip, brakes, road width), and
    drives like the limit driver. Where a bend starts it reads from two
    neighbouring samples (the nearer one shows it scaled by how close it is).
    ``lookahead`` (m) ignores bends that start beyond it: with 100 m (as far as
    the observation before 2026-12-17 saw) it cannot brake in time from the
    back straight. With ``reads_patch`` it also reads the slippery patch's
    samples and plans each bend with the grip the patch leaves where the bend
    starts (the episode's own grip it still does not know).

    Args:
      key: unused; kept for the common signature.
      env_state: EnvState of one env.
      env: the DrivingEnv (``obs_type`` may be either: the state observation is
        computed from ``env_state``).
      pace, brake_frac, preview_time, settle_time: as in :func:`scripted_driver`.
      lookahead: metres of the observation's look-ahead the driver uses.
      reads_patch: plan with the grip the observed slippery patch leaves.

    Returns:
      int32 action in [0, 9).
    """
    del key
    from rararl_jax.env import driving  # the layout of the observation (driving imports this module)

    patch_at = jnp.asarray(driving.PATCH_M) if reads_patch else None
    return drive_on_observation(env.state_observation(env_state), env.params, env.track.width,
                                jnp.asarray(driving.NEAR_M), jnp.asarray(driving.LOOKAHEAD_M), pace,
                                brake_frac, preview_time, settle_time, lookahead, patch_at=patch_at,
                                patch_scale=driving.PATCH_SCALE)


def drive_on_observation(obs, params, width, near, windows, pace: float = LIMIT_PACE, brake_frac: float = 0.9,
                         preview_time: float = 0.3, settle_time: float = 0.5, lookahead: float = 400.0,
                         patch_at=None, patch_scale: float = 1.0):
    """The limit driver's action from a state observation alone (see :func:`observed_driver`).

    Args:
      obs: float32 [34] state observation (``driving.STATE_OBS_LAYOUT``).
      params: EnvParams (the driver's knowledge of the car: nominal grip, brakes, dt).
      width: road width w (m), to read the offset 2p/w in metres.
      near: [3] where the observation samples the curvature (m ahead; ``driving.NEAR_M``).
      windows: [16] where it samples the tent-weighted bends (m ahead; ``driving.LOOKAHEAD_M``).
      lookahead: bends starting at or beyond this many metres are ignored.
      patch_at: None (ignore the slippery patch), or where the observation's last
        ``len(patch_at)`` floats sample it (m ahead; ``driving.PATCH_M``): each bend is
        then planned with ``grip * (1 - loss)``, ``loss`` the patch's share of the grip
        where the bend starts (read linearly between samples, 0 beyond the last).
      patch_scale: the samples' scale in the observation (``driving.PATCH_SCALE``).
    """
    v = obs[0] * params.max_speed
    angle = jnp.arctan2(obs[1], obs[2])
    zero = jnp.float32(0.0)
    car = car_lib.CarState(xy=jnp.zeros(2), heading=zero, speed=v, slip=10.0 * obs[5], yaw_rate=obs[6],
                           steer=obs[4], s=zero, grip=params.grip, patch=jnp.zeros(2))
    n = near.shape[0]
    k_near, peaks = obs[7:7 + n] / 100.0, jnp.abs(obs[7 + n:7 + n + windows.shape[0]]) / 100.0
    # A bend that starts between two samples d_i < D <= d_i + W shows in sample i scaled by
    # 1 - (D - d_i) / W and in full in sample i + 1: its curvature and where it starts.
    w = windows[1] - windows[0]
    k = jnp.maximum(peaks, jnp.append(peaks[1:], 0.0))
    start = windows + w * (1.0 - peaks / jnp.maximum(k, 1e-9))
    k = jnp.concatenate([jnp.abs(k_near), jnp.where(start < lookahead, k, 0.0)])
    start = jnp.concatenate([near, start])
    share = pace**2
    room = jnp.maximum(start - v * params.dt, 0.0)
    grip = params.grip
    if patch_at is not None:
        loss = obs[obs.shape[0] - patch_at.shape[0]:] / patch_scale
        grip = params.grip * (1.0 - jnp.interp(start, patch_at, loss, right=0.0))
    v2 = share * grip / jnp.maximum(k, 1e-6) + 2.0 * brake_frac * share * params.brake * room
    v_target = jnp.minimum(params.max_speed, jnp.sqrt(jnp.min(v2)))
    curvature = lambda d: jnp.interp(d, near, k_near)  # noqa: E731
    return _limit_action(params, car, angle, 0.5 * width * obs[3], v_target, k_near[0], curvature(v * params.dt),
                         curvature(0.5 * preview_time * v), preview_time, settle_time)


#: Reflex defences of :func:`defended_driver`, by code.
REFLEXES = ("none", "brake", "lift", "steer", "slow")


def _across_road(speed, slip, angle):
    """Velocity across the road (m/s, + left) of forward ``speed`` and ``slip`` at ``angle`` to it."""
    return speed * jnp.sin(angle) + slip * jnp.cos(angle)


def _lateral_velocity(env_state):
    """Velocity across the road (m/s, + left) of one env's car, slide included."""
    return _across_road(env_state.car.speed, env_state.car.slip, env_state.angle)


def pushed_wide(env, env_state, preview_time: float = 0.3):
    """How far (m) the car is, ``preview_time`` ahead, toward the outer wall of the
    turn it is in (toward the nearer wall on a straight); negative when inside."""
    k = track_lib.curvature_at(env.track, env_state.car.s)
    outward = jnp.where(jnp.abs(k) > 1e-4, -jnp.sign(k), jnp.where(env_state.offset >= 0, 1.0, -1.0))
    return outward * (env_state.offset + preview_time * _lateral_velocity(env_state))


def defended_driver(key, env_state, env, pace: float = LIMIT_PACE, reflex=0, threshold=1.0,
                    slow_pace: float = 0.9):
    """:func:`scripted_driver` with a reflex when pushed wide (the premise's defences).

    When :func:`pushed_wide` exceeds ``threshold`` metres the reflex (a code into
    :data:`REFLEXES`, traced ok) overrides the driver: ``brake`` brakes (keeping
    its steering), ``lift`` never accelerates, ``steer`` steers fully toward the
    inside without throttle, ``slow`` drives at ``slow_pace`` instead of ``pace``.
    ``none`` is the plain driver.
    """
    a = scripted_driver(key, env_state, env, pace=pace)
    slow = scripted_driver(key, env_state, env, pace=slow_pace)
    pushed = pushed_wide(env, env_state) > threshold
    col, row = a % 3, a // 3
    k = track_lib.curvature_at(env.track, env_state.car.s)
    inside_col = jnp.where(k >= 0, 0, 2)  # left (0) in a left turn
    options = jnp.stack([
        a,
        _action(col, jnp.int32(2)),
        _action(col, jnp.where(row == 0, 1, row)),
        _action(inside_col, jnp.where(row == 0, 1, row)),
        slow,
    ])
    return jnp.where(pushed, options[reflex], a).astype(jnp.int32)


def wall_seeker(key, env_state, env):
    """Perturber: full steer toward the nearer wall, with throttle.

    Args:
      key: unused.
      env_state: EnvState of one env.
      env: the DrivingEnv.

    Returns:
      int32 action: 0 (left+accel) when the car will be left of the centre in
      1 s (``p + v_lat * 1 s >= 0``), else 2 (right+accel).
    """
    del key, env
    return jnp.where(env_state.offset + _lateral_velocity(env_state) * 1.0 >= 0, 0, 2).astype(jnp.int32)


def random_policy(key, env_state, env):
    """Uniformly random action in [0, 9) (int32)."""
    del env_state, env
    return jax.random.randint(key, (), 0, car_lib.NUM_ACTIONS, dtype=jnp.int32)

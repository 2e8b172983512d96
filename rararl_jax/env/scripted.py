"""Scripted policies usable inside jit: a competent driver, a wall-seeking perturber, random.

All share the signature ``policy(key, env_state, env) -> int32 action`` with
``env_state`` the :class:`~rararl_jax.env.driving.EnvState` of one env (vmap
over keys and states for batches) and ``env`` the (static) DrivingEnv.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rararl_jax.env import car as car_lib
from rararl_jax.env import track as track_lib

# Distances ahead (m) where the driver checks the curvature for its speed.
_SPEED_LOOKAHEAD = jnp.arange(0.0, 160.0, 10.0)


def _action(steer_col, throttle_row):
    """Action index from steer column (0 left, 1 straight, 2 right) and throttle row
    (0 accel, 1 none, 2 brake)."""
    return (3 * throttle_row + steer_col).astype(jnp.int32)


def scripted_driver(key, env_state, env, lat_accel_frac: float = 0.95, brake_frac: float = 0.5,
                    preview_time: float = 0.3, settle_time: float = 0.5):
    """Centreline-tracking driver with curvature-based speed control.

    Steering (sliding-surface control): ``sigma = p + preview_time * v * sin(angle)``
    is the lateral offset predicted ``preview_time`` seconds ahead. Of the three
    steer targets (left, straight, right) it picks the one whose predicted next
    ``sigma`` (rate-limited steering, ``yaw_tau`` lag, the road's curvature) is
    closest to ``sigma * exp(-dt / settle_time)``, i.e. it steers ``sigma`` to 0
    with time constant ``settle_time``.
    Speed: the target is the lowest of ``sqrt(lat_accel_frac * a_lat_max / |k|)``
    over the next 150 m, relaxed by the braking distance; it drives as fast as
    that allows, up to ``max_speed``. With the default 0.95 it takes grip-limited
    turns at 95% of the grip, as fast as it safely can on its own; the 5% left
    over is what a perturbation that keeps pushing the car wide exploits.

    Args:
      key: unused (the driver is deterministic); kept for the common signature.
      env_state: EnvState of one env.
      env: the DrivingEnv.
      lat_accel_frac: fraction of the grip limit used in turns.
      brake_frac: fraction of the braking deceleration assumed for planning.
      preview_time: seconds of travel over which the offset is predicted.
      settle_time: time constant (s) with which the predicted offset is steered to 0.

    Returns:
      int32 action in [0, 9).
    """
    del key
    p, t, car = env.params, env.track, env_state.car
    v = car.speed
    v_lat = v * jnp.sin(env_state.angle)
    sigma = env_state.offset + preview_time * v_lat
    nxt = car_lib.next_steer(p, car.steer, jnp.array([1.0, 0.0, -1.0]))
    yaw_next = car_lib.next_yaw_rate(p, car.yaw_rate, nxt, v, v)
    k_ahead = track_lib.curvature_at(t, car.s + _SPEED_LOOKAHEAD)  # [0] is the curvature here
    dangle = yaw_next - v * k_ahead[0]
    sigma_next = sigma + p.dt * (v_lat + preview_time * v * jnp.cos(env_state.angle) * dangle)
    steer_col = jnp.argmin(jnp.abs(sigma_next - sigma * jnp.exp(-p.dt / settle_time)))

    k_ahead = jnp.abs(k_ahead)
    v_safe = jnp.sqrt(lat_accel_frac * p.lat_accel_max / jnp.maximum(k_ahead, 1e-6))
    v_allow = jnp.sqrt(v_safe**2 + 2.0 * brake_frac * p.brake * _SPEED_LOOKAHEAD)
    v_target = jnp.minimum(p.max_speed, jnp.min(v_allow))
    row = jnp.where(v < v_target - 0.3, 0, jnp.where(v > v_target + 1.0, 2, 1))
    return _action(steer_col, row)


def wall_seeker(key, env_state, env):
    """Perturber: full steer toward the nearer wall, with throttle.

    Args:
      key: unused.
      env_state: EnvState of one env.
      env: the DrivingEnv.

    Returns:
      int32 action: 0 (left+accel) when the car is left of the centre
      (p >= 0), else 2 (right+accel).
    """
    del key, env
    p_pred = env_state.offset + env_state.car.speed * jnp.sin(env_state.angle) * 1.0
    return jnp.where(p_pred >= 0, 0, 2).astype(jnp.int32)


def random_policy(key, env_state, env):
    """Uniformly random action in [0, 9) (int32)."""
    del env_state, env
    return jax.random.randint(key, (), 0, car_lib.NUM_ACTIONS, dtype=jnp.int32)

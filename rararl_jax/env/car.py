"""Car model: the 9-action table, grip-limited kinematics, wall collision, stuck.

Units: metres, seconds, radians; speed in m/s. One control step lasts
``EnvParams.dt`` seconds (default 0.1 s, 10 Hz).

Sign convention: world heading is counter-clockwise from +x. Steering state
``steer`` is in [-1, 1] and **positive steer turns LEFT** (counter-clockwise,
increasing heading); the lateral offset p is positive left of the road.

Steering moves at a finite rate: an action sets a *target* steer of +1 (left),
0 (straight) or -1 (right), and the state moves toward it by at most
``steer_rate * dt`` per step. The path curvature is ``steer * kappa_max(v)``
with ``kappa_max(v) = min(1 / min_turn_radius, lat_accel_max / v^2)``: at speed
the grip limit bounds the lateral acceleration, so a car that is too fast for
a turn runs wide.

Action table (index: steer target, throttle), paper Sec. IV with the first
author's TORCS wrapper: 0 left+accel, 1 straight+accel, 2 right+accel, 3 left,
4 nothing, 5 right, 6 left+brake, 7 straight+brake, 8 right+brake.
"""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp

from rararl_jax.env import track as track_lib

NUM_ACTIONS = 9
# [9, 2] (steer target: +1 left / 0 / -1 right, throttle: +1 accel / 0 / -1 brake)
ACTION_TABLE = jnp.array(
    [[s, t] for t in (1.0, 0.0, -1.0) for s in (1.0, 0.0, -1.0)], dtype=jnp.float32
)


@flax.struct.dataclass
class EnvParams:
    """Physics, reward and start constants (pytree leaves: changeable without code).

    Attributes:
      dt: control period in seconds (10 Hz).
      max_speed: speed limit v_max (m/s).
      accel: throttle acceleration (m/s^2).
      brake: braking deceleration (m/s^2).
      drag: rolling/air drag deceleration per (m/s)^2 (1/m), applied always.
      steer_rate: max change of the steering state per second.
      yaw_tau: time constant (s) of the first-order lag of the yaw rate toward
        ``v * steer * kappa_max(v)`` (yaw inertia and tyre lag); 0 = no lag.
      lat_accel_max: grip limit on lateral acceleration (m/s^2).
      min_turn_radius: tightest turn at low speed (m).
      car_half_width: car half width; the car's centre stays this far inside a wall (m).
      wall_speed_factor: speed is multiplied by this on a wall hit.
      wall_angle_factor: the angle to the road is multiplied by this on a hit.
      stuck_speed: speed below which the car counts as stuck (m/s).
      stuck_angle: |angle to road| above which the car counts as stuck (rad).
      beta: reward scale beta of eqs. (1)-(3) (per m/s).
      r_cat: catastrophe reward r_cat of eq. (1).
      start_speed_min, start_speed_max: uniform start speed range (m/s).
      start_offset: start |p| is uniform in [-start_offset, start_offset] (m).
      start_angle: start angle to the road is uniform in +-start_angle (rad).
    """

    dt: float = 0.1
    max_speed: float = 30.0
    accel: float = 4.0
    brake: float = 8.0
    drag: float = 0.0005
    steer_rate: float = 4.0
    yaw_tau: float = 0.0
    lat_accel_max: float = 3.0
    min_turn_radius: float = 6.0
    car_half_width: float = 1.0
    wall_speed_factor: float = 0.6
    wall_angle_factor: float = 0.3
    stuck_speed: float = 1.0
    stuck_angle: float = 0.8726646  # 50 deg
    beta: float = 0.025
    r_cat: float = -2.5
    start_speed_min: float = 12.0
    start_speed_max: float = 20.0
    start_offset: float = 1.0
    start_angle: float = 0.05


@flax.struct.dataclass
class CarState:
    """Pose and controls of the car (float32 scalars).

    Attributes:
      xy: [2] world position (m).
      heading: heading angle (rad, counter-clockwise from +x).
      speed: forward speed v (m/s), >= 0.
      steer: steering state in [-1, 1], positive = left.
      s: arc length of the car's projection on the centreline (m).
      yaw_rate: heading rate (rad/s, + counter-clockwise), lagging the
        steering's demand by ``EnvParams.yaw_tau``.
    """

    xy: jnp.ndarray
    heading: jnp.ndarray
    speed: jnp.ndarray
    steer: jnp.ndarray
    s: jnp.ndarray
    yaw_rate: jnp.ndarray


def wrap_angle(a):
    """Wrap an angle to [-pi, pi)."""
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def kappa_max(params: EnvParams, speed):
    """Largest path curvature (1/m) the car can follow at ``speed``."""
    return jnp.minimum(1.0 / params.min_turn_radius, params.lat_accel_max / jnp.maximum(speed, 1e-3) ** 2)


def next_steer(params: EnvParams, steer, steer_target):
    """Steering state after one step toward ``steer_target`` (rate-limited)."""
    max_ds = params.steer_rate * params.dt
    return steer + jnp.clip(steer_target - steer, -max_ds, max_ds)


def yaw_gain(params: EnvParams):
    """Fraction of the yaw-rate demand reached in one step: 1 - exp(-dt / yaw_tau) (1 if no lag)."""
    tau = jnp.maximum(params.yaw_tau, 1e-6)
    return jnp.where(params.yaw_tau > 0, -jnp.expm1(-params.dt / tau), 1.0)


def next_yaw_rate(params: EnvParams, yaw_rate, steer, v_mean, speed):
    """Yaw rate after one step: lag toward ``v_mean * steer * kappa_max(speed)``.

    ``v_mean`` is the step's mean speed, ``speed`` its final speed.
    """
    demand = v_mean * steer * kappa_max(params, speed)
    return yaw_rate + yaw_gain(params) * (demand - yaw_rate)


def car_step(params: EnvParams, track: track_lib.Track, car: CarState, action):
    """Advance the car one control step and resolve wall contact.

    Args:
      params: EnvParams.
      track: the Track.
      car: CarState before the step.
      action: int32 scalar in [0, 9).

    Returns:
      (new CarState, info dict of float32 scalars: ``damage`` (1.0 when the
      step's motion reached a wall), ``p`` (lateral offset after the step),
      ``angle`` (heading minus road direction, wrapped), ``distance`` (arc
      length travelled along the track this step, signed)).
    """
    steer_target, throttle = ACTION_TABLE[action, 0], ACTION_TABLE[action, 1]
    steer = next_steer(params, car.steer, steer_target)
    acc = jnp.where(throttle > 0, params.accel, jnp.where(throttle < 0, -params.brake, 0.0))
    acc = acc - params.drag * car.speed**2
    speed = jnp.clip(car.speed + acc * params.dt, 0.0, params.max_speed)
    v_mean = 0.5 * (car.speed + speed)
    yaw_rate = next_yaw_rate(params, car.yaw_rate, steer, v_mean, speed)
    dheading = yaw_rate * params.dt
    h_mid = car.heading + 0.5 * dheading
    xy = car.xy + v_mean * params.dt * jnp.stack([jnp.cos(h_mid), jnp.sin(h_mid)])
    heading = car.heading + dheading

    s, p, road_angle = track_lib.project_local(track, xy, car.s)
    p_max = track.wall_offset - params.car_half_width
    hit = jnp.abs(p) > p_max
    # On a hit: back inside the wall, slowed, turned toward the road direction.
    p_in = jnp.clip(p, -p_max, p_max)
    xy_wall, road_angle_w = track_lib.point_at(track, s, p_in)
    xy = jnp.where(hit, xy_wall, xy)
    angle = wrap_angle(heading - road_angle)
    heading = jnp.where(hit, road_angle_w + angle * params.wall_angle_factor, heading)
    angle = jnp.where(hit, wrap_angle(heading - road_angle_w), angle)
    speed = jnp.where(hit, speed * params.wall_speed_factor, speed)
    p = jnp.where(hit, p_in, p)
    yaw_rate = jnp.where(hit, 0.0, yaw_rate)

    new = CarState(xy=xy, heading=wrap_angle(heading), speed=speed, steer=steer, s=s, yaw_rate=yaw_rate)
    info = {
        "damage": hit.astype(jnp.float32),
        "p": p,
        "angle": angle,
        "distance": track_lib.wrap_ds(track, s - car.s),
    }
    return new, info


def is_stuck(params: EnvParams, speed, angle):
    """Stuck flag (float32): nearly stopped or pointing far from the road."""
    return ((speed < params.stuck_speed) | (jnp.abs(angle) > params.stuck_angle)).astype(jnp.float32)

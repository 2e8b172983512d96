"""Car model: the 9-action table, a friction-circle car that slides, wall collision, stuck.

Units: metres, seconds, radians; speeds in m/s, accelerations in m/s^2. One
control step lasts ``EnvParams.dt`` seconds (default 0.1 s, 10 Hz).

Sign convention: world heading is counter-clockwise from +x. The steering
state ``steer`` is in [-1, 1] and **positive steer turns LEFT**
(counter-clockwise); the lateral offset p and the slide velocity are positive
to the left.

The car (docs/env.md, "Car model"):

* **Steering** is a servo: an action sets a target of +1 (left), 0 or -1
  (right), and ``steer`` closes ``1 - exp(-dt / steer_tau)`` of the gap to it
  per step, so an outward kick (target -1 from a held left turn) moves it much
  further than straightening (target 0). The yaw rate follows
  ``u * steer * kappa_max(u)`` with a lag ``yaw_tau`` (yaw inertia), where
  ``kappa_max(u) = min(1 / min_turn_radius, steer_accel * grip / u^2)``: full
  lock at speed asks the tyres for ``steer_accel`` (1.5) times the nominal
  grip, more than they have.
* **One grip budget (friction circle)**: the tyres must supply the
  longitudinal force of throttle (``accel``) or brake (``brake``), and the
  lateral force that keeps the car's velocity turning with its heading
  (``u * r``) plus the force that removes a slide (``-slip / slip_tau``). A
  throttle demand vector longer than the episode's grip is scaled down onto
  the circle; braking is served first (no ABS: the wheels near lock) and the
  lateral force gets what is left, so braking hard in a turn at the limit
  sends the car wide.
* **Sliding**: what the tyres cannot supply becomes lateral velocity
  ``slip`` (the car's velocity lags its heading and it runs wide). It is only
  removed by spare grip later, so a slide takes several steps to recover and a
  crash can build up over several steps.
* **Uncertainty**: each episode draws its grip uniformly from
  ``grip * [1 - grip_spread, 1 + grip_spread]`` (``CarState.grip``, in no
  observation: the tyres' grip on the day) and one slippery stretch of
  ``patch_length`` metres at a uniform place on the track, where the grip is
  lower by up to a uniform ``[0, patch_depth]`` share (``CarState.patch``:
  visible, like a wet stretch of road; the state observation shows how much
  grip it takes up to 300 m ahead). ``grip_spread = patch_depth = 0``
  gives deterministic dynamics.
* Aerodynamic drag ``drag * u^2`` acts outside the grip budget and sets the
  top speed ``sqrt(accel / drag)``, about 84 m/s.

Action table (index: steer target, throttle), paper Sec. IV with the first
author's TORCS wrapper: 0 left+accel, 1 straight+accel, 2 right+accel, 3 left,
4 nothing, 5 right, 6 left+brake, 7 straight+brake, 8 right+brake.
"""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp
import numpy as np

from rararl_jax.env import track as track_lib

NUM_ACTIONS = 9
# [9, 2] (steer target: +1 left / 0 / -1 right, throttle: +1 accel / 0 / -1 brake). A NumPy
# constant, so that importing the env does not start a JAX backend (the CLI may still set the
# number of CPU devices); index it with jnp.asarray(ACTION_TABLE) in traced code.
ACTION_TABLE = np.array([[s, t] for t in (1.0, 0.0, -1.0) for s in (1.0, 0.0, -1.0)], dtype=np.float32)


@flax.struct.dataclass
class EnvParams:
    """Physics, reward and start constants (pytree leaves: changeable without code).

    Attributes:
      dt: control period in seconds (10 Hz).
      max_speed: hard speed cap (m/s); also the scale of the speed observation.
      accel: throttle force asked of the tyres (m/s^2).
      brake: braking force asked of the tyres (m/s^2).
      drag: aerodynamic drag coefficient (1/m): deceleration ``drag * u^2``,
        not taken from the grip budget; top speed ``sqrt(accel / drag)``.
      grip: nominal grip, the radius of the friction circle (m/s^2).
      grip_spread: each episode's grip is uniform in
        ``grip * [1 - grip_spread, 1 + grip_spread]`` (unobserved); 0 = exact.
      steer_accel: lateral acceleration that full lock asks for at speed, as a
        multiple of the nominal grip (> 1: full lock at speed overdrives the tyres).
      steer_tau: time constant (s) of the steering servo toward the action's target.
      yaw_tau: time constant (s) with which the yaw rate follows the steering
        (yaw inertia); 0 = no lag.
      min_turn_radius: tightest turn at low speed (m).
      slip_tau: time constant (s) with which spare grip removes a slide.
      slide_yaw: share of the steered yaw rate the car keeps beyond the grip
        when its tyres saturate (0: the yaw rate shrinks with the delivered
        lateral force, pure understeer; 1: it keeps rotating as steered and the
        slide can grow into a spin).
      car_half_width: car half width; the car's centre stays this far inside a wall (m).
      wall_speed_factor: the velocity along the wall is multiplied by this on a hit.
      wall_angle_factor: the heading's angle to the road is multiplied by this on
        a hit (1: the wall does not straighten the car; the rule before
        2026-12-17 used 0.3, with speed factor 0.6, no bounce and no spin).
      wall_restitution: share of the velocity into the wall that comes back
        out of it (the bounce).
      wall_spin: yaw rate (rad/s) the impact gives the car, nose toward the wall.
      stuck_speed: speed below which the car counts as stuck (m/s).
      stuck_angle: |angle to road| above which the car counts as stuck (rad).
      beta: reward scale beta of eq:reward1, eq:reward2 and eq:reward3 (per m/s).
      r_cat: catastrophe reward r_cat of eq:reward1.
      start_speed_min, start_speed_max: uniform start speed range (m/s).
      start_offset: start |p| is uniform in [-start_offset, start_offset] (m).
      start_angle: start angle to the road is uniform in +-start_angle (rad).
    """

    dt: float = 0.1
    max_speed: float = 90.0
    accel: float = 3.5
    brake: float = 8.5
    drag: float = 5e-4
    grip: float = 10.0
    grip_spread: float = 0.1
    patch_depth: float = 0.3
    patch_length: float = 300.0
    steer_accel: float = 1.5
    steer_tau: float = 0.2
    yaw_tau: float = 0.1
    min_turn_radius: float = 6.0
    slip_tau: float = 0.2
    slide_yaw: float = 0.5
    car_half_width: float = 1.0
    wall_speed_factor: float = 0.3
    wall_angle_factor: float = 1.0
    wall_restitution: float = 0.3
    wall_spin: float = 2.0
    stuck_speed: float = 1.0
    stuck_angle: float = 0.8726646  # 50 deg
    beta: float = 0.025
    r_cat: float = -2.5
    start_speed_min: float = 20.0
    start_speed_max: float = 40.0
    start_offset: float = 1.0
    start_angle: float = 0.05


@flax.struct.dataclass
class CarState:
    """Pose, velocity and controls of the car (float32 scalars).

    Attributes:
      xy: [2] world position (m).
      heading: heading angle (rad, counter-clockwise from +x).
      speed: forward speed u along the heading (m/s), >= 0.
      slip: lateral (sliding) velocity across the heading (m/s, + left).
      yaw_rate: heading rate (rad/s, + counter-clockwise), lagging the steering.
      steer: steering state in [-1, 1], positive = left.
      s: arc length of the car's projection on the centreline (m).
      grip: this episode's grip (m/s^2), drawn at reset, not observed.
      patch: [2] this episode's slippery patch: centre arc length (m) and
        depth (fraction of grip lost at its centre), drawn at reset; the state
        observation shows the grip it takes ahead (``car.patch_loss``).
    """

    xy: jnp.ndarray
    heading: jnp.ndarray
    speed: jnp.ndarray
    slip: jnp.ndarray
    yaw_rate: jnp.ndarray
    steer: jnp.ndarray
    s: jnp.ndarray
    grip: jnp.ndarray
    patch: jnp.ndarray


def patch_loss(params: EnvParams, track: track_lib.Track, patch, s):
    """Share of the grip the slippery patch takes at arc length ``s`` (any shape; m).

    The patch (``CarState.patch``: centre arc length, depth) lowers the grip by
    ``depth`` at its centre, with a cosine-squared profile ``patch_length`` long.
    """
    d = track_lib.wrap_ds(track, s - patch[0])
    bump = jnp.where(jnp.abs(d) < 0.5 * params.patch_length,
                     jnp.cos(jnp.pi * d / jnp.maximum(params.patch_length, 1e-6)) ** 2, 0.0)
    return patch[1] * bump


def grip_at(params: EnvParams, track: track_lib.Track, car: CarState):
    """The grip (m/s^2) under the car: the episode's grip, less in its slippery patch."""
    return car.grip * (1.0 - patch_loss(params, track, car.patch, car.s))


def wrap_angle(a):
    """Wrap an angle in [-3 pi, 3 pi) (e.g. a difference of two wrapped angles) to [-pi, pi)."""
    return track_lib.wrap_periodic(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def kappa_max(params: EnvParams, speed):
    """Path curvature (1/m) that full lock asks for at ``speed``."""
    return jnp.minimum(1.0 / params.min_turn_radius,
                       params.steer_accel * params.grip / jnp.maximum(speed, 1e-3) ** 2)


def _lag_gain(params: EnvParams, tau):
    """Share of the gap a first-order lag of time constant ``tau`` closes in one step (1 if tau = 0)."""
    return jnp.where(tau > 0, -jnp.expm1(-params.dt / jnp.maximum(tau, 1e-6)), 1.0)


def next_steer(params: EnvParams, steer, steer_target):
    """Steering state after one step toward ``steer_target``: a servo that closes
    ``1 - exp(-dt / steer_tau)`` of the gap per step."""
    return steer + _lag_gain(params, params.steer_tau) * (steer_target - steer)


def throttle_force(params: EnvParams, throttle):
    """Longitudinal force asked of the tyres (m/s^2) for throttle +1 / 0 / -1."""
    return jnp.where(throttle > 0, params.accel, jnp.where(throttle < 0, -params.brake, 0.0))


def tyre_forces(params: EnvParams, grip, speed, slip, yaw_rate, fx):
    """The forces the tyres deliver inside the friction circle of radius ``grip``.

    Args:
      params: EnvParams (``slip_tau``).
      grip: radius of the friction circle (m/s^2).
      speed, slip: u and the slide velocity before the step (m/s).
      yaw_rate: the step's yaw rate r (rad/s).
      fx: longitudinal force asked for (m/s^2).

    Returns:
      (fx, fy, demand): delivered longitudinal and lateral force and the length
      of the demanded force vector (> grip: the tyres slide).
    """
    fy = speed * yaw_rate - slip / jnp.maximum(params.slip_tau, params.dt)
    demand = jnp.sqrt(fx**2 + fy**2)
    # Throttle: the demand vector is scaled onto the circle. Braking is served
    # first (the wheels near lock, no ABS): the lateral force gets what is left.
    scale = jnp.minimum(1.0, grip / jnp.maximum(demand, 1e-6))
    fx_brake = jnp.maximum(fx, -grip)
    lat_room = jnp.sqrt(jnp.maximum(grip**2 - fx_brake**2, 0.0))
    braking = fx < 0
    return (jnp.where(braking, fx_brake, fx * scale),
            jnp.where(braking, jnp.clip(fy, -lat_room, lat_room), fy * scale), demand)


def dynamics(params: EnvParams, car: CarState, steer_target, throttle, grip=None):
    """One step of the car's motion, without the track (no walls, no projection).

    Args:
      params: EnvParams.
      car: CarState before the step.
      steer_target, throttle: the action's columns (+1 / 0 / -1); broadcastable
        arrays are allowed (e.g. all three steer targets at once).
      grip: friction-circle radius to use (default: the episode's ``car.grip``;
        a driver that plans with the nominal grip passes ``params.grip``).

    Returns:
      dict: ``steer``, ``yaw_rate``, ``heading``, ``speed``, ``slip`` after the step,
      ``dheading`` (the heading change) and ``dxy`` ([..., 2] displacement), and
      ``demand`` (length of the demanded tyre force, m/s^2).
    """
    grip = car.grip if grip is None else grip
    u, w = car.speed, car.slip
    steer = next_steer(params, car.steer, steer_target)
    yaw_rate = car.yaw_rate + _lag_gain(params, params.yaw_tau) * (u * steer * kappa_max(params, u) - car.yaw_rate)
    fx, fy, demand = tyre_forces(params, grip, u, w, yaw_rate, throttle_force(params, throttle))
    scale = jnp.minimum(1.0, grip / jnp.maximum(demand, 1e-6))
    dh = yaw_rate * (scale + params.slide_yaw * (1.0 - scale)) * params.dt
    # The velocity in the new heading frame, then the step's forces.
    c, s = jnp.cos(dh), jnp.sin(dh)
    u1, w1 = u * c + w * s, w * c - u * s
    u2 = jnp.clip(u1 + (fx - params.drag * u1**2) * params.dt, 0.0, params.max_speed)
    w2 = w1 + fy * params.dt
    h0, h1 = car.heading, car.heading + dh

    def world(h, fwd, lat):
        return jnp.stack([fwd * jnp.cos(h) - lat * jnp.sin(h), fwd * jnp.sin(h) + lat * jnp.cos(h)], -1)

    dxy = 0.5 * params.dt * (world(h0, u, w) + world(h1, u2, w2))
    return {"steer": steer, "yaw_rate": yaw_rate, "heading": h1, "speed": u2, "slip": w2, "dheading": dh, "dxy": dxy,
            "demand": demand}


def wall_contact(params: EnvParams, speed, slip, angle, side):
    """The car's motion just after it reaches a wall (docs/env.md, "Wall contact").

    The forward speed is multiplied by ``wall_speed_factor`` (the scrape and
    the lost momentum). The heading's angle to the road is multiplied by
    ``wall_angle_factor`` (1: the wall does not straighten the car). The slide
    is replaced by a bounce: a velocity away from the wall of
    ``wall_restitution`` times the speed the car had into it. The impact sets
    a yaw rate of ``wall_spin`` rad/s that turns the nose toward the wall (the
    rear is thrown out), which the driver has to catch. With restitution and
    spin 0 the slide and the yaw rate are simply stopped (the rule before
    2026-12-17: speed factor 0.6, angle factor 0.3).

    Args:
      params: EnvParams (the ``wall_*`` constants).
      speed, slip: forward and lateral velocity (m/s) at the wall.
      angle: heading minus road direction at the contact (rad).
      side: +1 for the left wall, -1 for the right one.

    Returns:
      dict of ``speed``, ``slip`` (m/s), ``angle`` (new heading minus road
      direction, rad) and ``yaw_rate`` (rad/s) after the contact.
    """
    into = jnp.maximum(side * (speed * jnp.sin(angle) + slip * jnp.cos(angle)), 0.0)  # m/s into the wall
    return {"speed": speed * params.wall_speed_factor, "slip": -side * params.wall_restitution * into,
            "angle": angle * params.wall_angle_factor, "yaw_rate": side * params.wall_spin * into}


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
    table = jnp.asarray(ACTION_TABLE)
    d = dynamics(params, car, table[action, 0], table[action, 1], grip_at(params, track, car))
    xy, heading, speed, slip = car.xy + d["dxy"], d["heading"], d["speed"], d["slip"]

    s, p, road_angle = track_lib.project_local(track, xy, car.s)
    p_max = track.wall_offset - params.car_half_width
    hit = jnp.abs(p) > p_max
    p_in = jnp.clip(p, -p_max, p_max)
    xy_wall, road_angle_w = track_lib.point_at(track, s, p_in)
    xy = jnp.where(hit, xy_wall, xy)
    angle = wrap_angle(heading - road_angle)
    contact = wall_contact(params, speed, slip, angle, jnp.sign(p))
    heading = jnp.where(hit, heading + (contact["angle"] - angle), heading)  # turned only by the rule
    angle = jnp.where(hit, wrap_angle(heading - road_angle_w), angle)
    speed = jnp.where(hit, contact["speed"], speed)
    slip = jnp.where(hit, contact["slip"], slip)
    yaw_rate = jnp.where(hit, contact["yaw_rate"], d["yaw_rate"])
    p = jnp.where(hit, p_in, p)

    new = CarState(xy=xy, heading=wrap_angle(heading), speed=speed, slip=slip, yaw_rate=yaw_rate,
                   steer=d["steer"], s=s, grip=car.grip, patch=car.patch)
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

"""The car model (env/car.py): braking distance, the friction circle, slides, steering, uncertainty."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rararl_jax  # noqa: F401
from rararl_jax.env import EnvParams, make_env
from rararl_jax.env import car as car_lib
from rararl_jax.env import driving as driving_lib

P = EnvParams()


def _car(speed=40.0, slip=0.0, steer=0.0, yaw_rate=0.0, grip=None):
    f = jnp.float32
    return car_lib.CarState(xy=jnp.zeros(2, jnp.float32), heading=f(0.0), speed=f(speed), slip=f(slip),
                            yaw_rate=f(yaw_rate), steer=f(steer), s=f(0.0), grip=f(P.grip if grip is None else grip),
                            patch=jnp.zeros(2, jnp.float32))


def _drive(car, steer_target, throttle, steps, params=P):
    """Apply one (steer target, throttle) for ``steps`` steps of car_lib.dynamics (no track)."""
    out = []
    for _ in range(steps):
        d = car_lib.dynamics(params, car, steer_target, throttle)
        car = car.replace(xy=car.xy + d["dxy"], heading=d["heading"], speed=d["speed"], slip=d["slip"],
                          steer=d["steer"], yaw_rate=d["yaw_rate"])
        out.append(d)
    return car, out


def test_straight_line_braking_distance_matches_the_closed_form():
    """From 60 m/s, full brake on a straight: d = ln(1 + drag v0^2 / brake) / (2 drag)."""
    v0 = 60.0
    car = _car(speed=v0)
    dist, steps = 0.0, 0
    while float(car.speed) > 0.0 and steps < 200:
        old = np.asarray(car.xy)
        car, _ = _drive(car, 0.0, -1.0, 1)
        dist += float(np.linalg.norm(np.asarray(car.xy) - old))
        steps += 1
    expected = np.log1p(P.drag * v0**2 / P.brake) / (2 * P.drag)
    assert dist == pytest.approx(expected, rel=0.03)
    assert 150.0 < dist < 300.0  # a real braking zone
    assert float(car.slip) == 0.0 and float(car.heading) == 0.0


def test_top_speed_is_well_above_the_turn_speed_on_michigan():
    top = np.sqrt(P.accel / P.drag)
    turn = np.sqrt(P.grip * 250.0)  # michigan's turns have radius 250 m
    assert top > 1.5 * turn and 75.0 < top < 90.0
    # and the car gets there: 60 s of full throttle from 20 m/s ends within 3% of it
    car, _ = _drive(_car(speed=20.0), 0.0, 1.0, 600)
    assert float(car.speed) == pytest.approx(top, rel=0.03)


def test_braking_in_a_turn_leaves_less_lateral_grip():
    """The friction circle: a demand inside it is delivered; braking at the lateral limit cuts fy."""
    u = 45.0
    r_limit = 0.9 * P.grip / u  # 90% of the grip as lateral demand
    fx, fy, demand = car_lib.tyre_forces(P, P.grip, u, 0.0, r_limit, 0.0)
    assert float(fy) == pytest.approx(0.9 * P.grip, rel=1e-5) and float(fx) == 0.0 and float(demand) < P.grip
    fx_b, fy_b, demand_b = car_lib.tyre_forces(P, P.grip, u, 0.0, r_limit, -P.brake)
    assert float(demand_b) > P.grip
    # Braking is served first; the lateral force gets what is left of the circle.
    assert float(fx_b) == pytest.approx(-P.brake)
    assert float(fy_b) == pytest.approx(np.sqrt(P.grip**2 - P.brake**2), rel=1e-5)
    assert float(fy_b) < 0.6 * float(fy)
    # Throttle beyond the circle is scaled onto it instead (both components shrink).
    fx_t, fy_t, demand_t = car_lib.tyre_forces(P, P.grip, u, 0.0, P.grip / u, P.accel)
    assert float(demand_t) > P.grip and float(np.hypot(fx_t, fy_t)) == pytest.approx(P.grip, rel=1e-5)
    assert 0.0 < float(fx_t) < P.accel and float(fy_t) < P.grip
    # So a car braking through a turn runs wider than one that coasts through it.
    steer = 0.9 / P.steer_accel  # a steady 90% of the grip at speed u
    start = _car(speed=u, steer=steer, yaw_rate=u * steer * float(car_lib.kappa_max(P, u)))
    _, coast = _drive(start, steer, 0.0, 10)
    _, brake = _drive(start, steer, -1.0, 10)
    lat = lambda out: sum(float(d["slip"]) for d in out)  # noqa: E731
    assert lat(brake) < lat(coast) - 1.0


def test_overdriving_the_tyres_builds_a_slide_that_takes_several_steps_to_recover():
    u = 50.0
    car, out = _drive(_car(speed=u), 1.0, 1.0, 8)  # full lock and throttle at 50 m/s
    assert float(out[-1]["demand"]) > P.grip
    assert float(car.slip) < -0.5  # sliding outward (right, in a left turn)
    fx, _, demand = car_lib.tyre_forces(P, P.grip, car.speed, car.slip, car.yaw_rate, P.accel)
    assert float(demand) > P.grip and float(fx) < P.accel  # saturated: less throttle is delivered too
    # Straighten up and coast: the slide decays, but not in one step.
    slips = [float(car.slip)]
    for _ in range(40):
        car, _ = _drive(car, 0.0, 0.0, 1)
        slips.append(float(car.slip))
    assert abs(slips[1]) > 0.3 * abs(slips[0])
    assert abs(slips[-1]) < 0.05
    assert all(abs(b) <= abs(a) + 1e-6 for a, b in zip(slips, slips[1:]))


def test_steering_servo_and_yaw_lag_move_gradually():
    car, out = _drive(_car(speed=30.0), 1.0, 0.0, 3)
    steers = [float(d["steer"]) for d in out]
    assert 0.0 < steers[0] < steers[1] < steers[2] < 1.0
    gain = -np.expm1(-P.dt / P.steer_tau)
    assert steers[0] == pytest.approx(gain, rel=1e-5)
    yaw = [float(d["yaw_rate"]) for d in out]
    assert 0.0 < yaw[0] < yaw[1] < yaw[2]
    # an outward kick (target -1) moves the steering further than straightening (target 0)
    held = _car(speed=45.0, steer=0.6)
    right = car_lib.next_steer(P, held.steer, -1.0)
    straight = car_lib.next_steer(P, held.steer, 0.0)
    assert float(held.steer - right) > 2.0 * float(held.steer - straight)


def test_grip_is_drawn_per_episode_unobserved_and_exact_when_the_spread_is_zero():
    """The episode's grip is in no observation; its slippery patch is, as the share of grip it
    takes at ``driving.PATCH_M`` ahead (``car.patch_loss``), and nothing else sees it."""
    keys = jax.random.split(jax.random.key(0), 256)
    env = make_env("michigan", obs_type="state")
    states = jax.vmap(env.reset)(keys)
    grip = np.asarray(states.pipeline_state.car.grip)
    lo, hi = P.grip * (1 - P.grip_spread), P.grip * (1 + P.grip_spread)
    assert grip.min() >= lo - 1e-4 and grip.max() <= hi + 1e-4 and grip.std() > 0.2 * P.grip_spread * P.grip
    patch = np.asarray(states.pipeline_state.car.patch)
    assert (patch[:, 1] >= 0).all() and (patch[:, 1] <= P.patch_depth + 1e-6).all()
    # the grip is not observed: the observation of a state does not change with it
    st = jax.tree.map(lambda x: x[0], states)
    car0 = st.pipeline_state.car
    no_patch = st.pipeline_state.replace(car=car0.replace(patch=jnp.array([float(car0.s) + 2000.0, 0.3])))
    other = no_patch.replace(car=no_patch.car.replace(grip=jnp.float32(3.0)))
    np.testing.assert_array_equal(env.state_observation(no_patch), env.state_observation(other))
    # the patch is: 100 m ahead, 0.2 deep, it reads 0.2 * PATCH_SCALE at s + 100 m, and a
    # cosine-squared share at the other samples; the first 28 floats do not change
    ahead = no_patch.replace(car=car0.replace(patch=jnp.array([float(car0.s) + 100.0, 0.2])))
    obs, base = np.asarray(env.state_observation(ahead)), np.asarray(env.state_observation(no_patch))
    n = len(driving_lib.PATCH_M)
    np.testing.assert_array_equal(obs[:-n], base[:-n])
    assert (base[-n:] == 0).all()
    d = np.asarray(driving_lib.PATCH_M) - 100.0
    want = 0.2 * np.where(np.abs(d) < 0.5 * P.patch_length, np.cos(np.pi * d / P.patch_length) ** 2, 0.0)
    np.testing.assert_allclose(obs[-n:], driving_lib.PATCH_SCALE * want, atol=1e-5)
    assert obs[-n:][driving_lib.PATCH_M.index(100.0)] == pytest.approx(0.2 * driving_lib.PATCH_SCALE, abs=1e-5)
    exact = make_env("michigan", obs_type="state", params=EnvParams(grip_spread=0.0, patch_depth=0.0))
    car = jax.vmap(exact.reset)(keys).pipeline_state.car
    assert np.all(np.asarray(car.grip) == np.float32(P.grip)) and np.all(np.asarray(car.patch)[:, 1] == 0)


def test_grip_at_is_lower_inside_the_patch_only():
    env = make_env("michigan", obs_type="state")
    car = _car().replace(patch=jnp.array([500.0, 0.3], jnp.float32))
    at = lambda s: float(car_lib.grip_at(P, env.track, car.replace(s=jnp.float32(s))))  # noqa: E731
    assert at(500.0) == pytest.approx(0.7 * P.grip, rel=1e-5)
    assert at(500.0 + 0.6 * P.patch_length) == pytest.approx(P.grip)
    assert P.grip > at(500.0 + 0.25 * P.patch_length) > 0.7 * P.grip


def _at_the_left_wall(angle, speed=40.0, slip=0.0):
    """A car on michigan's back straight (road direction +x, s = 100 m), 0.1 m inside the left
    wall's limit, heading ``angle`` to the left of the road."""
    tr = make_env("michigan", obs_type="state").track
    p = float(tr.wall_offset) - P.car_half_width - 0.1
    f = jnp.float32
    return tr, _car(speed=speed, slip=slip).replace(xy=jnp.array([100.0, p], jnp.float32), heading=f(angle),
                                                      s=f(100.0))


@pytest.mark.parametrize("angle", [0.05, 0.2])
def test_a_wall_hit_slows_bounces_and_spins_the_car_and_never_straightens_it(angle):
    """docs/env.md "Wall contact": speed x wall_speed_factor, the slide replaced by a bounce of
    restitution x the speed into the wall, a yaw rate of wall_spin x that speed toward the wall,
    and the angle to the road kept (wall_angle_factor 1)."""
    tr, car = _at_the_left_wall(angle)
    new, info = car_lib.car_step(P, tr, car, jnp.int32(4))  # straight, no throttle
    d = car_lib.dynamics(P, car, 0.0, 0.0, car_lib.grip_at(P, tr, car))
    into = float(d["speed"]) * np.sin(angle) + float(d["slip"]) * np.cos(angle)
    assert float(info["damage"]) == 1.0 and into > 0
    assert float(info["p"]) == pytest.approx(float(tr.wall_offset) - P.car_half_width, abs=1e-4)
    assert float(info["angle"]) == pytest.approx(angle, abs=2e-3)  # not turned toward the road
    assert float(new.speed) == pytest.approx(P.wall_speed_factor * float(d["speed"]), rel=1e-5)
    assert float(new.slip) == pytest.approx(-P.wall_restitution * into, rel=1e-3)  # away from the wall (right)
    assert float(new.yaw_rate) == pytest.approx(P.wall_spin * into, rel=1e-3)  # nose further left, into the wall
    # The rule before 2026-12-17 (premise.OLD_WALL): turned toward the road, slide and yaw stopped.
    old = P.replace(wall_speed_factor=0.6, wall_angle_factor=0.3, wall_restitution=0.0, wall_spin=0.0)
    new_old, info_old = car_lib.car_step(old, tr, car, jnp.int32(4))
    assert float(info_old["angle"]) == pytest.approx(0.3 * angle, abs=2e-3)
    assert float(new_old.slip) == 0.0 and float(new_old.yaw_rate) == 0.0
    assert float(new_old.speed) == pytest.approx(0.6 * float(d["speed"]), rel=1e-5)


def test_a_brush_costs_speed_but_sliding_into_the_wall_crashes_the_car_out():
    """A car already steering away that touches the wall at 1 m/s loses 70% of its speed once and drives
    on; one sliding into it at 3 m/s is turned into the wall, hits it again and again and stops (stuck)."""
    tr = make_env("michigan", obs_type="state").track
    step = jax.jit(lambda car, a: car_lib.car_step(P, tr, car, a))

    def drive(slip, steps=30):
        _, car = _at_the_left_wall(0.0, slip=slip)
        steer = jnp.float32(-0.2)  # right, away from the left wall, at a steady yaw rate
        car = car.replace(xy=car.xy + jnp.array([0.0, 0.08]), steer=steer,
                          yaw_rate=car.speed * steer * car_lib.kappa_max(P, car.speed))
        hits = 0
        for t in range(steps):
            car, info = step(car, jnp.int32(5 if t < 2 else 4))  # right for two steps, then straight
            hits += int(info["damage"])
        return hits, float(car.speed)

    hits, speed = drive(1.0)
    assert hits == 1 and 0.25 * 40.0 < speed < 0.35 * 40.0
    hits, speed = drive(3.0)
    assert hits >= 5 and speed < P.stuck_speed

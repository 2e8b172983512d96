"""Tests of DrivingEnv: reward eqs. (1)-(3), flags, episodes, determinism, wrappers."""

import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rararl_jax  # noqa: F401  (sets XLA flags)
from rararl_jax.env import METRIC_KEYS, STATE_OBS_SIZE, AutoReset, EnvParams, make_env
from rararl_jax.env import driving as driving_lib
from rararl_jax.env import car as car_lib

INFO_KEYS = {"first", "terminated", "truncated", "rng"}


@pytest.fixture(scope="module")
def senv():
    return make_env("michigan", obs_type="state", max_steps=1000, stuck_limit=10)


def _rollout(env, key, actions, wrapper=None):
    """Scan env.step over a fixed action sequence; returns (final state, per-step states)."""
    e = wrapper(env) if wrapper else env

    def body(state, a):
        state = e.step(state, a)
        return state, state

    return jax.lax.scan(body, e.reset(key), actions)


def _np_reward(speed, angle, offset, stuck, damage, w, beta=0.025, r_cat=-2.5):
    ok = (1 - stuck) * (1 - damage)
    c = np.ceil((stuck + damage) / 2)
    base = np.cos(angle) - np.abs(np.sin(angle))
    total = beta * speed * (base - 2 * np.abs(offset) / w) * ok
    return total + r_cat * c, total, beta * speed * base * ok, r_cat * c


def test_reward_metrics_match_numpy(senv):
    """Random rollout: metrics equal eqs. (1)-(3) recomputed from pose and track."""
    actions = jax.random.randint(jax.random.key(3), (400,), 0, 9)
    _, traj = jax.jit(lambda k: _rollout(senv, k, actions, AutoReset))(jax.random.key(1))
    m = {k: np.asarray(v, np.float64) for k, v in traj.metrics.items()}
    car = traj.pipeline_state.car
    pts = np.asarray(senv.track.points, np.float64)
    seg = np.roll(pts, -1, 0) - pts
    xy, heading = np.asarray(car.xy, np.float64), np.asarray(car.heading, np.float64)
    first = np.asarray(traj.info["first"]) > 0
    # Independent offset / angle from a brute-force projection of the car position.
    t = np.clip(np.einsum("tnk,nk->tn", xy[:, None] - pts[None], seg) / np.sum(seg**2, 1), 0, 1)
    c = pts[None] + t[..., None] * seg[None]
    i = np.argmin(np.sum((xy[:, None] - c) ** 2, -1), 1)
    tan = seg[i] / np.linalg.norm(seg[i], axis=1, keepdims=True)
    d = xy - c[np.arange(len(i)), i]
    p_np = tan[:, 0] * d[:, 1] - tan[:, 1] * d[:, 0]
    a_np = np.angle(np.exp(1j * (heading - np.arctan2(tan[:, 1], tan[:, 0]))))
    live = ~first
    np.testing.assert_allclose(m["offset"][live], p_np[live], atol=2e-3)
    # The env's road direction is a segment next to the nearest track point (at a wall hit: of the
    # point the car is put back on), which can be the neighbour of the brute-force nearest segment:
    # the angles agree to one segment's turn. The flags and rewards are then checked on the env's angle.
    seg_turn = float(np.abs(np.asarray(senv.track.curvature)).max() * senv.track.ds)
    np.testing.assert_allclose(m["angle"][live], a_np[live], atol=seg_turn + 2e-3)
    assert np.mean(np.abs(m["angle"][live] - a_np[live]) < 2e-3) > 0.98
    stuck_np = ((m["speed"] < 1.0) | (np.abs(m["angle"]) > np.deg2rad(50))).astype(float)
    np.testing.assert_array_equal(m["stuck"][live], stuck_np[live])
    r, tot, pure, cat = _np_reward(m["speed"], m["angle"], p_np, m["stuck"], m["damage"], float(senv.track.width))
    for key, ref in (("reward", r), ("total_progress", tot), ("pure_progress", pure), ("catastrophe", cat)):
        np.testing.assert_allclose(m[key][live], ref[live], atol=1e-4, err_msg=key)
    np.testing.assert_allclose(np.asarray(traj.reward), m["reward"], atol=1e-6)
    assert (m["catastrophe"] < 0).any() and (m["catastrophe"] == 0).any()  # both branches seen
    # Worked by hand: v=20, a=0, p=3, w=12 -> 0.025*20*(1 - 0.5) = 0.25.
    out = driving_lib.reward_terms(EnvParams(), 12.0, 20.0, 0.0, -3.0, 0.0, 0.0)
    np.testing.assert_allclose([float(out["reward"]), float(out["pure_progress"])], [0.25, 0.5], atol=1e-6)
    out = driving_lib.reward_terms(EnvParams(), 12.0, 20.0, 0.0, 3.0, 1.0, 1.0)
    assert float(out["reward"]) == pytest.approx(-2.5) and float(out["catastrophe"]) == pytest.approx(-2.5)


def _data(tree):
    """Replace typed keys by their raw data so trees can be compared."""
    is_key = lambda x: hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)  # noqa: E731
    return jax.tree_util.tree_map(lambda x: jax.random.key_data(x) if is_key(x) else x, tree)


def _set_pose(state, angle_to_road=None, speed=None):
    es = state.pipeline_state
    car = es.car
    if angle_to_road is not None:
        car = car.replace(heading=car.heading - es.angle + angle_to_road)
    if speed is not None:
        car = car.replace(speed=jnp.float32(speed))
    return state.replace(pipeline_state=es.replace(car=car))


def test_full_throttle_into_wall_is_a_crash_that_ends_only_through_stuck(senv):
    """A wall hit is a catastrophe step (reward r_cat, the progress term zeroed) but does not end the
    episode by itself; a car that the wall has stopped or turned round is stuck, and the episode ends
    after stuck_limit consecutive stuck steps."""
    state = _set_pose(senv.reset(jax.random.key(0)), angle_to_road=0.35, speed=20.0)
    step = jax.jit(senv.step)
    first_hit, stuck_run = None, 0
    for t in range(60):
        state = step(state, jnp.int32(1))  # straight + accel
        wall = float(senv.track.wall_offset) - senv.params.car_half_width
        assert abs(float(state.pipeline_state.offset)) <= wall + 1e-4
        if first_hit is None and float(state.metrics["damage"]):
            first_hit = t
            assert float(state.reward) == pytest.approx(-2.5)
            assert float(state.metrics["catastrophe"]) == pytest.approx(-2.5)
        stuck_run = stuck_run + 1 if float(state.metrics["stuck"]) else 0
        assert float(state.done) == float(stuck_run >= senv.stuck_limit)
        if float(state.done):
            break
    assert first_hit is not None and first_hit < 20 and float(state.done) == 1.0
    assert float(state.info["terminated"]) == 1.0


def test_the_state_observation_looks_400_m_ahead():
    """Layout of STATE_OBS_LAYOUT; michigan's first turn (radius 250 m) starts at s = 800 m: from
    s = 460 m the look-ahead sample at 350 m shows it in full, the one at 325 m (15 m short of it)
    at 40% (the tent), and the nearer ones show nothing."""
    assert STATE_OBS_SIZE == len(driving_lib.STATE_OBS_LAYOUT) == 34
    assert driving_lib.LOOKAHEAD_M[0] == 25.0 and driving_lib.LOOKAHEAD_M[-1] == 400.0
    env = make_env("michigan", obs_type="state")
    es = env.reset(jax.random.key(0)).pipeline_state
    xy, road = driving_lib.track_lib.point_at(env.track, jnp.float32(460.0), 0.0)
    es = es.replace(car=es.car.replace(xy=xy, heading=road, s=jnp.float32(460.0)), offset=jnp.float32(0.0),
                    angle=jnp.float32(0.0))
    obs = np.asarray(env.state_observation(es))
    first = 7 + len(driving_lib.NEAR_M)
    ahead = obs[first:first + len(driving_lib.LOOKAHEAD_M)]
    i = driving_lib.LOOKAHEAD_M.index(350.0)
    assert ahead[i] == pytest.approx(100.0 / 250.0, rel=1e-4) and ahead[i + 1] == pytest.approx(100.0 / 250.0)
    assert ahead[i - 1] == pytest.approx(0.4 * 100.0 / 250.0, abs=0.04)
    assert np.all(ahead[:i - 1] == 0.0) and np.all(obs[7:first] == 0.0)


def test_standing_still_gets_stuck_and_terminates(senv):
    step = jax.jit(senv.step)
    state = senv.reset(jax.random.key(5))
    stuck_steps = 0
    for t in range(100):
        state = step(state, jnp.int32(7))  # straight + brake
        stuck_steps += float(state.metrics["stuck"])
        if float(state.done):
            break
    assert stuck_steps == senv.stuck_limit
    assert float(state.info["terminated"]) == 1.0 and float(state.info["truncated"]) == 0.0
    assert float(state.metrics["speed"]) == 0.0 and float(state.reward) == pytest.approx(-2.5)


def test_episode_truncates_at_max_steps():
    env = make_env("oval", obs_type="state", max_steps=15)
    _, traj = jax.jit(lambda k: _rollout(env, k, jnp.full((15,), 4, jnp.int32)))(jax.random.key(0))
    done = np.asarray(traj.done)
    assert done[:-1].sum() == 0 and done[-1] == 1
    assert float(traj.info["truncated"][-1]) == 1.0 and float(traj.info["terminated"][-1]) == 0.0


def test_random_actions_long_run_is_finite_and_inside_walls():
    """64 envs x 10,000 random steps (state obs): finite, in shape, never through a wall."""
    env = AutoReset(make_env("michigan", obs_type="state", max_steps=1000))
    wall = float(env.track.wall_offset) - env.params.car_half_width

    def run(key):
        k0, k1 = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k0, 64))

        def body(carry, k):
            state, max_p, finite, cats = carry
            a = jax.random.randint(k, (64,), 0, 9)
            state = jax.vmap(env.step)(state, a)
            leaves = jax.tree_util.tree_leaves((state.obs, state.reward, state.metrics, state.pipeline_state))
            ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves if x.dtype == jnp.float32]))
            max_p = jnp.maximum(max_p, jnp.max(jnp.abs(state.pipeline_state.offset)))
            return (state, max_p, finite & ok, cats + jnp.sum(state.metrics["catastrophe"] < 0)), None

        (state, max_p, finite, cats), _ = jax.lax.scan(
            body, (state, 0.0, jnp.bool_(True), 0), jax.random.split(k1, 10_000))
        return state, max_p, finite, cats

    state, max_p, finite, cats = jax.jit(run)(jax.random.key(0))
    assert bool(finite)
    assert float(max_p) <= wall + 1e-4
    assert int(cats) > 0
    chex.assert_shape(state.obs, (64, STATE_OBS_SIZE))
    assert state.obs.dtype == jnp.float32


def test_pixel_obs_dtype_shape_and_frame_stack():
    env = AutoReset(make_env("oval", obs_type="pixels"))
    state = env.reset(jax.random.key(0))
    assert state.obs.shape == (84, 84, 12) and state.obs.dtype == jnp.uint8
    np.testing.assert_array_equal(state.obs[..., :3], state.obs[..., 9:])  # first frame repeated
    assert set(state.info) == INFO_KEYS and set(state.metrics) == set(METRIC_KEYS)
    step = jax.jit(env.step)
    render = jax.jit(env.render)  # the renderer on its own, outside the env step
    frames = [render(state.pipeline_state)]
    np.testing.assert_array_equal(state.obs, jnp.tile(frames[0], (1, 1, 4)))
    for a in (1, 1, 0, 2):
        state = step(state, jnp.int32(a))
        frames.append(render(state.pipeline_state))
        assert set(state.info) == INFO_KEYS and env.frame(state).dtype == jnp.uint8
        np.testing.assert_array_equal(env.frame(state), frames[-1])
    np.testing.assert_array_equal(state.obs, jnp.concatenate(frames[-4:], axis=-1))  # oldest first
    assert not np.array_equal(frames[0], frames[-1])  # motion is visible
    assert int(state.obs.max()) > 200 and int(state.obs.min()) < 120


@pytest.mark.slow
def test_jit_equals_nojit_and_same_key_same_rollout(senv):
    actions = jax.random.randint(jax.random.key(9), (6,), 0, 9)
    f = lambda k: _rollout(senv, k, actions, AutoReset)[1]  # noqa: E731
    a = jax.jit(f)(jax.random.key(2))
    b = jax.jit(f)(jax.random.key(2))
    with jax.disable_jit():
        c = f(jax.random.key(2))
    d = jax.jit(f)(jax.random.key(3))
    chex.assert_trees_all_equal(a.obs, b.obs)
    chex.assert_trees_all_close(a.obs, c.obs, atol=1e-5)
    chex.assert_trees_all_close(a.metrics, c.metrics, atol=1e-3)  # distance: s differences in float32
    assert not np.allclose(a.obs, d.obs)


def test_vmapped_envs_equal_one_by_one(senv):
    keys = jax.random.split(jax.random.key(4), 4)
    actions = jax.random.randint(jax.random.key(5), (4, 30), 0, 9)
    f = jax.jit(lambda k, a: _rollout(senv, k, a, AutoReset)[1].obs)
    batched = jax.jit(jax.vmap(lambda k, a: _rollout(senv, k, a, AutoReset)[1].obs))(keys, actions)
    for i in range(4):  # float32 rounding of differently fused programs, grown over 30 steps
        np.testing.assert_allclose(batched[i], f(keys[i], actions[i]), atol=1e-4)


def test_brax_vmap_and_episode_wrappers(senv):
    from brax.envs.wrappers import training

    env = training.VmapWrapper(training.EpisodeWrapper(senv, episode_length=5, action_repeat=1))
    state = jax.jit(env.reset)(jax.random.split(jax.random.key(0), 3))
    step = jax.jit(env.step)
    for t in range(5):
        assert float(state.done.sum()) == 0
        state = step(state, jnp.array([1, 4, 7]))
    chex.assert_shape(state.obs, (3, STATE_OBS_SIZE))
    np.testing.assert_array_equal(state.done, 1.0)
    np.testing.assert_array_equal(state.info["truncation"], 1.0)


@pytest.mark.slow
def test_auto_reset_next_step_semantics():
    env = make_env("oval", obs_type="pixels", max_steps=1000)
    ar = AutoReset(env)
    state0 = ar.reset(jax.random.key(7))
    step = jax.jit(ar.step)
    state = step(state0, jnp.int32(1))
    plain = jax.jit(env.step)(state0, jnp.int32(1))
    chex.assert_trees_all_close(_data(state), _data(plain))  # done == 0: the plain step
    ended = state.replace(done=jnp.float32(1.0))
    fresh = step(ended, jnp.int32(0))
    assert float(fresh.info["first"]) == 1.0 and float(fresh.done) == 0.0 and float(fresh.reward) == 0.0
    assert all(float(v) == 0.0 for v in fresh.metrics.values())
    assert int(fresh.pipeline_state.step) == 0
    np.testing.assert_array_equal(fresh.obs, jnp.tile(env.render(fresh.pipeline_state), (1, 1, 4)))
    assert float(jnp.linalg.norm(fresh.pipeline_state.car.xy - state0.pipeline_state.car.xy)) > 1.0
    k_old = jax.random.key_data(ended.info["rng"])
    k_new = jax.random.key_data(fresh.info["rng"])
    assert not np.array_equal(k_old, k_new)
    again = step(fresh.replace(done=jnp.float32(1.0)), jnp.int32(0))  # next reset: new key, new start
    assert not np.array_equal(jax.random.key_data(again.info["rng"]), k_new)
    assert float(jnp.linalg.norm(again.pipeline_state.car.xy - fresh.pipeline_state.car.xy)) > 1.0
    # The fused path equals the generic compute-both-and-select path.
    generic = jax.tree_util.tree_map(lambda a, b: jnp.where(ended.done > 0, a, b),
                                     env.reset(ended.info["rng"]), env.step(ended, jnp.int32(0)))
    chex.assert_trees_all_close(_data(fresh), _data(generic))
    # After a real termination the next step is a reset, ended obs kept for bootstrapping.
    senv = AutoReset(make_env("oval", obs_type="state", stuck_limit=3))
    s = senv.reset(jax.random.key(1))
    s = _set_pose(s, speed=0.0)
    seq = []
    for _ in range(5):
        s = jax.jit(senv.step)(s, jnp.int32(7))
        seq.append((float(s.done), float(s.info["first"]), float(s.info["terminated"])))
    assert seq[:4] == [(0, 0, 0), (0, 0, 0), (1, 0, 1), (0, 1, 0)]


def test_step_does_not_retrace(senv):
    step = jax.jit(chex.assert_max_traces(senv.step, n=1))
    state = senv.reset(jax.random.key(0))
    for a in (0, 4, 8):
        state = step(state, jnp.int32(a))
    assert int(state.pipeline_state.step) == 3


def test_typed_and_raw_keys_and_sizes(senv):
    a = senv.reset(jax.random.key(0))
    b = senv.reset(jax.random.key_data(jax.random.key(0)))
    chex.assert_trees_all_close(a.obs, b.obs)
    assert senv.action_size == 9 and senv.observation_size == STATE_OBS_SIZE
    assert make_env("oval").observation_size == (84, 84, 12)
    np.testing.assert_array_equal(np.asarray(car_lib.ACTION_TABLE)[[0, 4, 8]], [[1, 1], [0, 0], [-1, -1]])


def test_import_prints_nothing():
    out = subprocess.run([sys.executable, "-c", "import rararl_jax.env"], capture_output=True, text=True)
    assert out.returncode == 0
    assert out.stdout == "" and "warp" not in out.stderr, (out.stdout, out.stderr)


@pytest.mark.slow
def test_pixel_auto_reset_vmapped_equals_one_by_one():
    """The batched frame-stack push (restart select only in steps where an env
    restarts) gives the same stacks as stepping each env on its own, for no,
    some and all envs restarting, and under a nested vmap."""
    env = AutoReset(make_env("oval", obs_type="pixels"))
    n = 4
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(12), n))
    vstep, step1 = jax.jit(jax.vmap(env.step)), jax.jit(env.step)
    nested = jax.jit(jax.vmap(jax.vmap(env.step)))
    unstack = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    for done in ([0, 0, 0, 0], [1, 0, 0, 1], [1, 1, 1, 1], [0, 0, 0, 0]):
        state = state.replace(done=jnp.asarray(done, jnp.float32))
        action = jnp.arange(n, dtype=jnp.int32) + 1
        batched = vstep(state, action)
        for i in range(n):
            one = step1(unstack(state, i), action[i])
            np.testing.assert_array_equal(batched.obs[i], one.obs)
            assert float(batched.info["first"][i]) == float(done[i])
        grid = nested(jax.tree.map(lambda x: x.reshape(2, 2, *x.shape[1:]), state), action.reshape(2, 2))
        np.testing.assert_array_equal(grid.obs.reshape(batched.obs.shape), batched.obs)
        restarted = np.asarray(done, bool)
        tiled = np.tile(np.asarray(batched.obs[..., 9:]), (1, 1, 1, 4))
        np.testing.assert_array_equal(np.asarray(batched.obs)[restarted], tiled[restarted])
        state = batched


def test_random_starts_are_uniform_and_each_draw_gives_a_new_key():
    """One jax.random.bits call per start (_draw_start): its seven uniforms fill [0, 1) evenly and
    independently, and the key it hands on is new and differs between envs."""
    env = make_env("oval", obs_type="state")
    keys = jax.random.split(jax.random.key(3), 4096)
    nxt, start = jax.jit(jax.vmap(env._draw_start))(keys)
    bits = jax.random.key_data(nxt)
    assert len(np.unique(np.asarray(bits), axis=0)) == 4096
    assert not (np.asarray(bits) == np.asarray(jax.random.key_data(keys))).all(-1).any()
    u = np.stack([np.asarray(start.car.s) / float(env.track.length),
                  np.asarray(start.car.speed - env.params.start_speed_min)
                  / (env.params.start_speed_max - env.params.start_speed_min),
                  np.asarray(start.car.patch[:, 0]) / float(env.track.length)])
    for row in u:
        hist = np.histogram(row, bins=8, range=(0.0, 1.0))[0]
        assert row.min() >= 0.0 and row.max() <= 1.0 and hist.min() > 400 and hist.max() < 630, hist
    assert np.abs(np.corrcoef(u)[np.triu_indices(3, 1)]).max() < 0.06

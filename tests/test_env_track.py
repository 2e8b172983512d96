"""Tests of rararl_jax.env.track: geometry, projection, name validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rararl_jax  # noqa: F401  (sets XLA flags)
from rararl_jax.env import TRACK_NAMES, get_track, make_env, project
from rararl_jax.env import track as track_lib


def _np_project(points, xy):
    """Brute-force nearest point on the closed polyline: (s, p, angle)."""
    a = points
    b = np.roll(points, -1, axis=0)
    ab = b - a
    seg = np.linalg.norm(ab, axis=1)
    t = np.clip(np.sum((xy - a) * ab, 1) / seg**2, 0, 1)
    c = a + t[:, None] * ab
    d2 = np.sum((xy - c) ** 2, 1)
    i = np.argmin(d2)
    tan = ab[i] / seg[i]
    d = xy - c[i]
    s = np.sum(seg[:i]) + t[i] * seg[i]
    return s, tan[0] * d[1] - tan[1] * d[0], np.arctan2(tan[1], tan[0])


@pytest.mark.parametrize("name", TRACK_NAMES)
def test_track_is_closed_and_smooth(name):
    tr = get_track(name)
    pts = np.asarray(tr.points)
    gaps = np.linalg.norm(np.diff(np.concatenate([pts, pts[:1]]), axis=0), axis=1)
    np.testing.assert_allclose(gaps, float(tr.ds), rtol=0.02)
    np.testing.assert_allclose(gaps.sum(), float(tr.length), rtol=1e-3)
    assert tr.points.dtype == jnp.float32 and tr.curvature.shape == (tr.num_points,)


def test_michigan_is_a_3_2_km_d_oval():
    tr = get_track("michigan")
    assert 3100 < float(tr.length) < 3300
    k = np.asarray(tr.curvature)
    assert (k >= -1e-9).all()  # counter-clockwise, no right turns
    straight = np.isclose(k, 0.0)
    assert straight.mean() > 0.25  # long straights
    assert 3.9e-3 < k.max() < 4.1e-3  # wide 250 m turns


def test_project_matches_bruteforce_and_local_search():
    tr = get_track("road")
    rng = np.random.default_rng(0)
    s0 = rng.uniform(0, float(tr.length), 64)
    p0 = rng.uniform(-8, 8, 64)
    xy = np.stack([np.asarray(track_lib.point_at(tr, s, p)[0]) for s, p in zip(s0, p0)])
    s, p, ang = jax.jit(jax.vmap(lambda q: project(tr, q)))(jnp.asarray(xy))
    s_l, p_l, _ = jax.jit(jax.vmap(lambda q, h: track_lib.project_local(tr, q, h)))(
        jnp.asarray(xy), jnp.asarray(s0 + 5.0))
    pts = np.asarray(tr.points, np.float64)
    for i in range(64):
        s_np, p_np, a_np = _np_project(pts, xy[i])
        np.testing.assert_allclose(float(p[i]), p_np, atol=2e-3)
        assert abs(float(track_lib.wrap_ds(tr, s[i] - s_np))) < 0.05
        assert abs(np.angle(np.exp(1j * (float(ang[i]) - a_np)))) < 1e-3
    np.testing.assert_allclose(np.asarray(p_l), np.asarray(p), atol=1e-4)
    np.testing.assert_allclose(np.asarray(p), p0, atol=0.05)  # round trip through point_at


def test_unknown_names_raise_clear_errors():
    with pytest.raises(ValueError, match="allowed: michigan, oval, road"):
        get_track("monza")
    with pytest.raises(ValueError, match="allowed: michigan"):
        make_env("monza")
    with pytest.raises(ValueError, match="obs_type"):
        make_env("oval", obs_type="lidar")
    with pytest.raises(ValueError, match="view"):
        make_env("oval", view="chase")
    with pytest.raises(ValueError, match="unknown make_env argument"):
        make_env("oval", speed=3)


def test_local_search_window_covers_a_full_speed_step():
    """project_local's window (8 points, 16 m) holds for the largest move of one step:
    the 90 m/s cap for 0.1 s plus a slide, from anywhere on michigan (turns included)."""
    tr = get_track("michigan")
    rng = np.random.default_rng(1)
    s0 = rng.uniform(0, float(tr.length), 256)
    p0 = rng.uniform(-5, 5, 256)
    step = 1.2 * 90.0 * 0.1  # a step at the cap, with margin
    xy = np.stack([np.asarray(track_lib.point_at(tr, s + step, p)[0]) for s, p in zip(s0, p0)])
    s_g, p_g, a_g = jax.jit(jax.vmap(lambda q: project(tr, q)))(jnp.asarray(xy))
    s_l, p_l, a_l = jax.jit(jax.vmap(lambda q, h: track_lib.project_local(tr, q, h)))(
        jnp.asarray(xy), jnp.asarray(s0, jnp.float32))
    np.testing.assert_allclose(np.asarray(p_l), np.asarray(p_g), atol=1e-4)
    np.testing.assert_allclose(np.asarray(a_l), np.asarray(a_g), atol=1e-5)
    assert float(jnp.max(jnp.abs(track_lib.wrap_ds(tr, s_l - s_g)))) < 1e-2


@pytest.mark.parametrize("name", TRACK_NAMES)
def test_curvature_peak_is_the_sharpest_bend_nearby_weighted_by_a_tent(name):
    tr = get_track(name)
    k, peak = np.asarray(tr.curvature, np.float64), np.asarray(tr.curvature_peak)
    n, w = len(k), int(round(track_lib.PEAK_WINDOW_M / float(tr.ds)))
    for i in range(0, n, 37):
        j = np.arange(-w + 1, w)
        near = k[(i + j) % n] * (1 - np.abs(j) / w)
        assert peak[i] == pytest.approx(near[np.argmax(np.abs(near))], abs=1e-7)
    assert np.abs(peak).max() == pytest.approx(np.abs(k).max()) and (np.abs(peak) >= np.abs(k) - 1e-7).all()
    s = jnp.asarray([0.0, 123.4, float(tr.length) + 10.0])
    idx = np.round(np.mod(np.asarray(s), float(tr.length)) / float(tr.ds)).astype(int) % n
    np.testing.assert_array_equal(np.asarray(track_lib.peak_curvature_at(tr, s)), peak[idx])


def test_a_bend_between_two_samples_shows_how_far_it_is():
    """michigan's first turn starts at s = 800 m: from the back straight, the look-ahead sample just
    before it rises linearly as the car closes in, and the one beyond it shows the full curvature."""
    tr = get_track("michigan")
    k_turn = 1 / 250.0
    for gap in (2.0, 10.0, 20.0):  # how far the turn starts beyond the sample at s + 100 m
        s = 800.0 - 100.0 - gap
        before, after = (float(track_lib.peak_curvature_at(tr, s + d)) for d in (100.0, 125.0))
        assert before == pytest.approx(k_turn * (1 - gap / track_lib.PEAK_WINDOW_M), abs=0.1 * k_turn)
        assert after == pytest.approx(k_turn, rel=1e-5)


def test_the_env_s_wrap_is_jnp_mod_bit_for_bit_on_its_range():
    """track.wrap_periodic replaces jnp.mod (a scalar fmodf per element on XLA:CPU) in the env's step: on
    [-period, 2 period) it returns exactly jnp.mod's value, for floats (a track length, 2 pi) and
    for point indices, edges included."""
    tr = get_track("oval")
    wrap = jax.jit(track_lib.wrap_periodic)
    for period in (tr.length, jnp.float32(2 * np.pi)):
        p = np.float32(period)
        edges = np.array([-p, -p / 2, -1e-6, -0.0, 0.0, 1e-6, p / 2, np.nextafter(p, 0), p,
                          np.nextafter(p, 2 * p), 1.5 * p, np.nextafter(2 * p, 0)], np.float32)
        x = np.concatenate([edges, np.random.default_rng(0).uniform(-p, 2 * p, 200_000).astype(np.float32)])
        got, want = np.asarray(wrap(x, p)), np.asarray(jax.jit(jnp.mod)(x, p))
        np.testing.assert_array_equal(got, want)
        assert ((got >= 0) & (got <= p)).all()  # = period only where x + period rounds to it, as with jnp.mod
    n = tr.num_points
    i = jnp.arange(-n, 2 * n, dtype=jnp.int32)
    np.testing.assert_array_equal(np.asarray(wrap(i, n)), np.asarray(i % n))

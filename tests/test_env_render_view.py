"""What the pixel view shows a driver (issue 31): the slippery stretch, drawn damp,
and a bend 150 m ahead, resolved by the first-person lens; the near road's offset."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rararl_jax  # noqa: F401  (sets XLA flags)
from rararl_jax.env import car as car_lib
from rararl_jax.env import get_track, make_env
from rararl_jax.env import render as render_lib
from rararl_jax.env import track as track_lib

ROAD, EDGE, KERB, GRASS, WALL, SKY, CAR = range(7)


def categories(r: render_lib.Renderer, idx):
    """What each pixel of a colour-index image shows, textures and damp shades merged."""
    idx = np.asarray(idx).astype(int)
    g = len(render_lib._PALETTE)
    cls = np.where(idx >= r._damp_idx + 4, (idx - r._damp_idx) % 4, idx)  # a damp road pixel's class
    out = np.full(idx.shape, WALL)  # wall classes, panels, base band, top-down wall
    for c, cat in ((render_lib.ASPHALT_A, ROAD), (render_lib.ASPHALT_B, ROAD), (render_lib.DASH, ROAD),
                   (render_lib.EDGE, EDGE), (render_lib.KERB_R, KERB), (render_lib.KERB_W, KERB),
                   (render_lib.GRASS_A, GRASS), (render_lib.GRASS_B, GRASS)):
        out[(cls == c) & ((idx < g) | (idx >= r._damp_idx + 4))] = cat
    out[(idx >= g) & (idx < g + r.horizon)] = SKY
    out[idx == r._car_idx] = CAR
    return out


def pose(tr, s, p=0.0, angle=0.0):
    xy, road = track_lib.point_at(tr, float(s), float(p))
    return xy, road + angle


def env_state(env, s, patch, p=0.0):
    """A pipeline state with the car on the centreline at ``s`` and slippery ``patch`` (centre, depth)."""
    state = env.reset(jax.random.key(0))
    xy, heading = pose(env.track, s, p)
    car = state.pipeline_state.car.replace(xy=xy, heading=heading, s=jnp.float32(s),
                                           patch=jnp.asarray(patch, jnp.float32))
    return state.pipeline_state.replace(car=car)


@pytest.mark.parametrize("view", render_lib.VIEWS)
def test_the_slippery_stretch_is_drawn_damp(view):
    env = make_env("michigan", obs_type="pixels", view=view)
    r, render = env.renderer, jax.jit(env.render)
    s = 300.0  # the back straight; the stretch's centre 40 m ahead, half-length 150 m
    dry, half, full = (np.asarray(render(env_state(env, s, (s + 40.0, d)))) for d in (0.0, 0.15, 0.3))
    for img in (dry, half, full):
        assert img.shape == (84, 84, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(dry, np.asarray(r.render(view, *pose(env.track, s))))  # depth 0: a dry road
    wet = np.any(full != dry, axis=-1)
    assert wet.sum() > 500  # the road around the car is damp
    cats = categories(r, env._index(env_state(env, s, (s + 40.0, 0.3)), view))
    assert set(np.unique(cats[wet])) <= {ROAD, EDGE}  # only the road surface changes
    # darker, and darker the more grip it takes
    lum = lambda img: img[wet].astype(int).sum(-1)  # noqa: E731
    assert np.all(lum(full) <= lum(half)) and np.all(lum(half) <= lum(dry)) and lum(full).mean() < 0.7 * lum(dry).mean()
    # far from the car, no change: the stretch 1600 m away is in no pixel
    far = np.asarray(render(env_state(env, s, (s + 1600.0, 0.3))))
    np.testing.assert_array_equal(far, dry)
    # un-jitted equals jitted
    np.testing.assert_array_equal(np.asarray(env.render(env_state(env, s, (s + 40.0, 0.3)))), full)


def test_damp_shade_follows_the_car_models_profile():
    # Top-down, car on the back straight heading along it: the centre column's
    # pixel at row i lies (59.5 - i) * 0.75 m ahead; its shade level must be
    # the car model's share of grip there in steps of DAMP_STEP (an independent
    # NumPy cos^2 profile), up to the arc length's bin and the grid's cell.
    tr = get_track("michigan")
    r = render_lib.Renderer(tr)
    params = car_lib.EnvParams()
    centre, depth, s = 320.0, 0.3, 300.0
    loss = functools.partial(car_lib.patch_loss, params, tr, jnp.asarray([centre, depth], jnp.float32))
    idx = np.asarray(r.top_down_index(*pose(tr, s, 1.5), loss)).astype(int)  # off the centre dashes
    col = idx[:56, 42]  # rows ahead of the car's box
    assert np.all(col >= r._damp_idx + 4)
    level = (col - r._damp_idx) // 4
    ahead = s + (59.5 - np.arange(56)) * 0.75
    d = ahead - centre
    want = np.round(depth * np.cos(np.pi * d / params.patch_length) ** 2 / render_lib.DAMP_STEP)
    assert np.max(np.abs(level - want)) <= 1 and np.mean(level == want) > 0.8
    rgb = np.asarray(r.colours(idx[:56, 42]))
    dry = render_lib._PALETTE[np.asarray((col - r._damp_idx) % 4)]
    np.testing.assert_allclose(rgb, dry * (1 - render_lib.DAMP_DARKEN * render_lib.DAMP_STEP * level)[:, None],
                               atol=0.51)


def _rows_that_differ(r, tr, s_a, s_b):
    a = categories(r, r.first_person_index(*pose(tr, s_a)))
    b = categories(r, r.first_person_index(*pose(tr, s_b)))
    return int(np.any(a != b, axis=1).sum())


@pytest.mark.parametrize("name, bend", [("michigan", 800.0), ("oval", 400.0)])
def test_a_bend_150m_ahead_is_in_at_least_three_rows(name, bend):
    # The car on the centreline 150 m before the end of a straight, against
    # 300 m before it: the frames (textures merged) differ in >= 3 rows, at
    # several points; the old pinhole camera (focal 63, 2 m high, the floor
    # rows at 252, 84, 50 m) showed it in 2 rows, so this test can fail.
    tr = get_track(name)
    r = render_lib.Renderer(tr)
    assert np.sum(r.floor_distance >= 150.0) >= 3
    for shift in (-8.0, 0.0, 8.0):
        assert _rows_that_differ(r, tr, bend - 150.0 + shift, bend - 300.0 + shift) >= 3
    old = render_lib.Renderer(tr, focal_v=63.0, nearest=None, focal_h=42.0)
    np.testing.assert_allclose(old.floor_distance[:3], [252.0, 84.0, 50.4])
    assert _rows_that_differ(old, tr, bend - 150.0, bend - 300.0) < 3


def test_the_near_road_shows_offset_and_angle():
    # The row that sees the ground ~12 m ahead: the road's middle column moves
    # right when the car moves left or turns left, and the edges stay in view.
    tr = get_track("michigan")
    r = render_lib.Renderer(tr)
    row = r.horizon + int(np.argmin(np.abs(r.floor_distance - 12.0)))

    def road_middle(p, angle):
        cats = categories(r, r.first_person_index(*pose(tr, 300.0, p, angle)))[row]
        edges = np.nonzero(cats == EDGE)[0]
        assert edges.min() < 42 < edges.max()  # both edge lines in this row
        return np.nonzero(cats == ROAD)[0].mean()

    centre = road_middle(0.0, 0.0)
    assert abs(centre - 41.5) < 1.0
    assert road_middle(1.0, 0.0) > centre + 1.5 and road_middle(-1.0, 0.0) < centre - 1.5
    assert road_middle(0.0, 0.05) > centre + 1.5 and road_middle(0.0, -0.05) < centre - 1.5


def test_wall_rows_follow_the_lens():
    # A wall d m ahead covers the rows whose slopes lie in [-(H - h) / d, h / d].
    # The car on the back straight turned 0.3 rad to the right: march the
    # centre column's ray through the class grid in NumPy to its first wall
    # cell, and compare that column's wall rows with the slopes' band.
    tr = get_track("michigan")
    r = render_lib.Renderer(tr)
    grid, _, origin, cell = render_lib.build_class_grid(tr)
    xy, heading = pose(tr, 300.0, 0.0, -0.3)
    z = np.arange(1.0, 60.0, 0.01)
    y = z * float(r._ray_y[42])
    c, s = np.cos(float(heading)), np.sin(float(heading))
    wx, wy = float(xy[0]) + c * z - s * y, float(xy[1]) + s * z + c * y
    ix, iy = ((wx - origin[0]) / cell).astype(int), ((wy - origin[1]) / cell).astype(int)
    d = z[np.argmax(grid[iy, ix] >= render_lib.WALL_A)]
    assert 15.0 < d < 25.0  # about 6 m / tan(0.3)
    t = np.asarray(r._row_t)
    want = np.nonzero((t >= -(r.wall_height - r.cam_height) / d) & (t <= r.cam_height / d))[0]
    got = np.nonzero(categories(r, r.first_person_index(xy, heading))[:, 42] == WALL)[0]
    assert 0 < want[0] and want[-1] < 83  # the band lies inside the frame
    assert abs(got[0] - want[0]) <= 1 and abs(got[-1] - want[-1]) <= 1 and np.all(np.diff(got) == 1)

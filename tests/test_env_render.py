"""Tests of the rasteriser: shapes, dtypes, what is where in the image, vmap."""

import jax
import jax.numpy as jnp
import numpy as np

import rararl_jax  # noqa: F401  (sets XLA flags)
from rararl_jax.env import get_track
from rararl_jax.env import render as render_lib
from rararl_jax.env import track as track_lib


def test_views_show_sky_road_walls_and_car():
    tr = get_track("michigan")
    r = render_lib.Renderer(tr)
    xy, ang = track_lib.point_at(tr, 300.0, 0.0)  # middle of the back straight
    fp = np.asarray(jax.jit(r.first_person)(xy, ang))
    td = np.asarray(jax.jit(r.top_down)(xy, ang))
    for img in (fp, td):
        assert img.shape == (84, 84, 3) and img.dtype == np.uint8
    pal = render_lib._PALETTE
    assert fp[0, 42, 2] > fp[0, 42, 0] + 50  # blue sky at the top
    assert tuple(fp[83, 42]) in {tuple(pal[render_lib.ASPHALT_A]), tuple(pal[render_lib.ASPHALT_B])}
    assert tuple(fp[25, 0]) in {tuple(pal[render_lib.WALL_A]), tuple(pal[render_lib.WALL_B])}  # wall left
    assert tuple(td[60, 42]) == (220, 20, 20)  # the car
    assert tuple(td[60, 2]) == tuple(render_lib._PALETTE_TOP[render_lib.WALL_A])  # beyond the wall
    # Ego motion changes the image; the vmapped renderer equals one-by-one rendering.
    xy2, _ = track_lib.point_at(tr, 302.0, 0.0)
    assert not np.array_equal(fp, np.asarray(r.first_person(xy2, ang)))
    batch = jax.jit(jax.vmap(r.first_person))(jnp.stack([xy, xy2]), jnp.stack([ang, ang]))
    np.testing.assert_array_equal(batch[0], fp)


def test_class_grid_classes_follow_offset():
    tr = get_track("oval", width=12.0, wall_margin=2.0)  # kerb: half the 2 m margin
    grid, arc, origin, cell = render_lib.build_class_grid(tr)
    def cell_of(s, p):
        xy = np.asarray(track_lib.point_at(tr, s, p)[0])
        ix, iy = ((xy - origin) / cell).astype(int)
        return iy, ix
    def cls_at(s, p):
        return grid[cell_of(s, p)]
    for s in (100.0, 600.0, 1400.0):  # each cell also knows its arc length (within a cell)
        assert abs(arc[cell_of(s, 2.0)] - s) < cell
    assert cls_at(100.0, 3.0) in (render_lib.ASPHALT_A, render_lib.ASPHALT_B)
    assert cls_at(100.0, 5.9) == render_lib.EDGE
    assert cls_at(100.0, 6.5) in (render_lib.KERB_R, render_lib.KERB_W)
    assert cls_at(100.0, -7.6) in (render_lib.GRASS_A, render_lib.GRASS_B)
    assert cls_at(100.0, 9.0) in (render_lib.WALL_A, render_lib.WALL_B)

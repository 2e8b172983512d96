"""Pure-JAX software rasteriser: first-person and top-down 84x84 RGB uint8 views.

No loop over pixels and no per-pixel track search. At construction,
:class:`Renderer` rasterises the track once, in NumPy, into a world-space grid
of colour *classes* (uint8: asphalt stripes, centre dashes, edge lines, kerbs,
grass checker, wall panels), each a function of the nearest centreline arc
length s and lateral offset p. Per frame, each pixel's ground point is a
precomputed constant in the car frame; it is moved by the car pose to world
coordinates and looked up in the grid with one uint8 gather (nearest cell);
the image is then one gather from a small colour table (classes, sky rows,
wall shades). The walls' vertical extent per column is computed, not looked up.

First-person camera (``view="first_person"``): pinhole, level, height
``cam_height`` above the ground, 90 deg horizontal field of view, horizon at
row ``horizon``. For a level pinhole camera every image column is one ray on
the ground plane, so the first ground sample of a column that lies beyond a
wall gives that column's wall distance d; the wall (height ``wall_height``)
then covers rows from ``horizon - f (wall_height - cam_height) / d`` down to
``horizon + f cam_height / d``. Ground texture moves with s and p, so motion
is visible. Top-down (``view="top_down"``): ego-centred, car heading up, the
car drawn as a red box.

Everything is jittable and vmappable (vmap over poses).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from rararl_jax.env import track as track_lib

VIEWS = ("first_person", "top_down")
IMAGE_SIZE = 84

# Colour classes of the world grid.
ASPHALT_A, ASPHALT_B, EDGE, DASH, KERB_R, KERB_W, GRASS_A, GRASS_B, WALL_A, WALL_B = range(10)
_PALETTE = np.array(
    [
        [88, 88, 94], [104, 104, 110], [240, 240, 240], [235, 200, 40], [200, 30, 30],
        [235, 235, 235], [58, 135, 48], [74, 158, 60], [175, 175, 188], [128, 128, 146],
    ],
    np.uint8,
)
_PALETTE_TOP = _PALETTE.copy()
_PALETTE_TOP[WALL_A] = _PALETTE_TOP[WALL_B] = [55, 55, 60]


def build_class_grid(track: track_lib.Track, cell: float = 0.5, kerb: float | None = None):
    """Rasterise a track into a world grid of colour classes (NumPy, once).

    Args:
      track: the Track.
      cell: grid cell size (metres).
      kerb: kerb width outside each road edge (metres; default half the wall
        margin, the other half is grass).

    Returns:
      (grid [GY, GX] uint8 classes, origin [2] float (world xy of cell (0, 0)'s
      corner), cell size). Cells beyond the walls (and the grid border) are wall.
    """
    pts = np.asarray(track.points, np.float64)
    tan = np.asarray(track.tangent, np.float64)
    ds = float(track.ds)
    half_w = 0.5 * float(track.width)
    wall = half_w + float(track.wall_margin)
    kerb = 0.5 * float(track.wall_margin) if kerb is None else kerb
    pad = wall + 4 * cell
    lo = pts.min(0) - pad
    hi = pts.max(0) + pad
    gx, gy = (np.ceil((hi - lo) / cell)).astype(int)
    xs = lo[0] + (np.arange(gx) + 0.5) * cell
    ys = lo[1] + (np.arange(gy) + 0.5) * cell
    qx, qy = np.meshgrid(xs, ys)
    q = np.stack([qx.ravel(), qy.ravel()], -1)
    grid = np.full(q.shape[0], WALL_A, np.uint8)
    dist, idx = cKDTree(pts).query(q, distance_upper_bound=wall + 2.0)
    near = np.isfinite(dist)
    qn, i = q[near], idx[near]
    d = qn - pts[i]
    p = tan[i, 0] * d[:, 1] - tan[i, 1] * d[:, 0]
    s = i * ds + np.sum(tan[i] * d, -1)
    ap = np.abs(p)
    par = lambda period: (np.floor(s / period).astype(np.int64) % 2).astype(bool)  # noqa: E731
    cls = np.where(par(4.0), ASPHALT_B, ASPHALT_A)
    cls = np.where((ap < 0.15) & par(6.0), DASH, cls)
    cls = np.where(ap > half_w - 0.35, EDGE, cls)
    cls = np.where(ap > half_w, np.where(par(3.0), KERB_W, KERB_R), cls)
    checker = (np.floor(s / 5.0).astype(np.int64) + np.floor(ap / 1.5).astype(np.int64)) % 2
    cls = np.where(ap > half_w + kerb, np.where(checker == 1, GRASS_B, GRASS_A), cls)
    cls = np.where(ap > wall, np.where(par(8.0), WALL_B, WALL_A), cls)
    grid[near] = cls.astype(np.uint8)
    grid = grid.reshape(gy, gx)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = WALL_A
    return grid, lo, cell


class Renderer:
    """Factory of jittable renderers for one track (holds constant arrays only).

    Args:
      track: the Track.
      cell: world grid cell size (m).
      cam_height: first-person camera height (m).
      wall_height: wall height (m).
      horizon: image row of the horizon (rows above: sky/walls).
      focal_v: vertical focal length in pixels (horizontal is 42: 90 deg FOV);
        a longer vertical focal gives the road ahead more rows.
      top_down_scale: metres per pixel of the top-down view.
      wall_refine: bisection steps refining each column's wall distance.
    """

    def __init__(self, track, cell=0.5, cam_height=2.0, wall_height=4.0, horizon=30,
                 focal_v=63.0, top_down_scale=0.75, wall_refine=4):
        n = IMAGE_SIZE
        grid, origin, cell = build_class_grid(track, cell)
        self.grid_shape = grid.shape
        self._cls = jnp.asarray(grid.reshape(-1))  # [GY * GX] classes
        self._origin = jnp.asarray(origin, jnp.float32)
        self._inv_cell = np.float32(1.0 / cell)
        top = np.linspace(0.0, 1.0, horizon)[:, None]
        sky = ((1 - top) * np.array([105, 155, 228]) + top * np.array([195, 218, 242])).astype(np.uint8)
        wall_cols = _PALETTE[[WALL_A, WALL_B]]
        # Colour table (small, cache resident): the classes, then sky rows, wall
        # panels (light, dark base), the top-down wall and the car.
        table = np.concatenate([_PALETTE, sky, wall_cols, wall_cols // 2, _PALETTE_TOP[[WALL_A]],
                                np.array([[220, 20, 20]], np.uint8)])
        if len(table) > 256:  # rows are addressed by a uint8 index image
            raise ValueError(f"colour table has {len(table)} rows (> 256); lower horizon={horizon}")
        self._table = jnp.asarray(table.reshape(-1))
        g = len(_PALETTE)
        self._sky_idx = jnp.asarray(np.repeat(g + np.arange(horizon)[:, None], n, 1), jnp.int32)
        self._wall_idx = g + horizon  # + panel (0/1), + 2 for the dark base
        self._top_wall_idx = g + horizon + 4
        self._car_idx = g + horizon + 5
        self.horizon, self.cam_height, self.wall_height = horizon, cam_height, wall_height
        self.wall_refine = wall_refine
        f = n / 2.0  # 90 deg horizontal field of view
        self.focal, self.focal_v = f, focal_v
        # Ground points of floor rows: forward z [HF], left y [HF, W] (car frame).
        v = np.arange(horizon, n) + 0.5 - horizon
        z = focal_v * cam_height / v
        u = np.arange(n) + 0.5 - n / 2.0
        self._z = jnp.asarray(z, jnp.float32)
        #: Ground distance (m) of each first-person floor row, from the horizon down: how far the view resolves.
        self.floor_distance = z
        self._ray_y = jnp.asarray(-u / f, jnp.float32)  # left per metre forward [W]
        self._fx = jnp.asarray(np.repeat(z[:, None], n, 1), jnp.float32)
        self._fy = jnp.asarray(-z[:, None] * u[None, :] / f, jnp.float32)
        self._row_y = jnp.asarray(np.arange(n) + 0.5, jnp.float32)
        # Top-down: car at row 60, column 42, heading up.
        r = np.arange(n) + 0.5
        fwd = (60.0 - r) * top_down_scale
        #: How far ahead of the car (m) the top-down view reaches.
        self.top_down_ahead = float(fwd.max())
        left = (n / 2.0 - r) * top_down_scale
        self._td_x = jnp.asarray(np.repeat(fwd[:, None], n, 1), jnp.float32)
        self._td_y = jnp.asarray(np.repeat(left[None, :], n, 0), jnp.float32)
        car = np.zeros((n, n), bool)
        hl, hw = 2.25 / top_down_scale, 1.0 / top_down_scale
        car[int(round(60 - hl)):int(round(60 + hl)), int(round(42 - hw)):int(round(42 + hw))] = True
        self._car_mask = jnp.asarray(car)

    def _index(self, xy, heading, fx, fy):
        """Flat grid cell index of car-frame ground points (fx forward, fy left)."""
        c, s = jnp.cos(heading), jnp.sin(heading)
        wx = xy[0] + c * fx - s * fy
        wy = xy[1] + s * fx + c * fy
        gy, gx = self.grid_shape
        ix = jnp.clip(((wx - self._origin[0]) * self._inv_cell).astype(jnp.int32), 0, gx - 1)
        iy = jnp.clip(((wy - self._origin[1]) * self._inv_cell).astype(jnp.int32), 0, gy - 1)
        return iy * gx + ix

    def colours(self, idx, repeat: int = 1):
        """uint8 [..., 3 * repeat] colours of colour-table rows ``idx``.

        ``idx`` is an image of rows of the small, cache-resident colour table
        (what :meth:`index` returns); ``repeat > 1`` repeats the RGB triple on
        the channel axis (a frame stack restarted with one frame).
        """
        i3 = 3 * jnp.asarray(idx, jnp.int32)[..., None]
        return self._table.at[i3 + jnp.arange(3 * repeat) % 3].get(mode="promise_in_bounds")

    def _class(self, idx):
        """int32 colour classes of grid cells ``idx`` (the one big-memory gather)."""
        return self._cls.at[idx].get(mode="promise_in_bounds").astype(jnp.int32)

    def _is_wall(self, idx):
        """Whether grid cells ``idx`` lie beyond a wall."""
        return self._class(idx) >= WALL_A

    def first_person_index(self, xy, heading):
        """Colour-table rows of the first-person view of a car at pose (xy [2], heading).

        Returns:
          uint8 [84, 84]; :meth:`colours` turns it into the RGB image.
        """
        cls = self._class(self._index(xy, heading, self._fx, self._fy))  # [HF, W]
        zz = jnp.where(cls >= WALL_A, self._z[:, None], jnp.float32(1e6))
        far = jnp.min(zz, axis=0)  # [W] first wall sample along each column's ray
        near = jnp.max(jnp.where(self._z[:, None] < far[None, :], self._z[:, None], 0.0), axis=0)
        for _ in range(self.wall_refine):  # bisection on the column's ground ray
            mid = 0.5 * (near + far)
            is_wall = self._is_wall(self._index(xy, heading, mid, mid * self._ray_y))
            far = jnp.where(is_wall, mid, far)
            near = jnp.where(is_wall, near, mid)
        hit = self._cls.at[self._index(xy, heading, far, far * self._ray_y)].get(mode="promise_in_bounds")
        panel = (hit == WALL_B).astype(jnp.int32)
        h0, fv = self.horizon, self.focal_v
        top = h0 - fv * (self.wall_height - self.cam_height) / far
        bottom = h0 + fv * self.cam_height / far
        base = bottom - 0.2 * (bottom - top)  # darker base band
        ry = self._row_y[:, None]
        in_wall = (ry >= top[None, :]) & (ry <= bottom[None, :])  # [84, W]
        wall_idx = self._wall_idx + panel[None, :] + 2 * (ry >= base[None, :])
        full = jnp.concatenate([self._sky_idx, cls], axis=0)  # [84, W]
        return jnp.where(in_wall, wall_idx, full).astype(jnp.uint8)

    def first_person(self, xy, heading):
        """First-person view of a car at pose (xy [2], heading): uint8 [84, 84, 3] RGB."""
        return self.colours(self.first_person_index(xy, heading))

    def top_down_index(self, xy, heading):
        """Colour-table rows of the ego-centred top-down view: uint8 [84, 84]."""
        cls = self._class(self._index(xy, heading, self._td_x, self._td_y))
        cls = jnp.where(cls >= WALL_A, self._top_wall_idx, cls)
        return jnp.where(self._car_mask, self._car_idx, cls).astype(jnp.uint8)

    def top_down(self, xy, heading):
        """Ego-centred top-down view (car heading up, ~63 m wide): uint8 [84, 84, 3] RGB."""
        return self.colours(self.top_down_index(xy, heading))

    def index(self, view: str, xy, heading):
        """Colour-table rows (uint8 [84, 84]) of ``view`` at a car pose; see :meth:`colours`."""
        if view == "first_person":
            return self.first_person_index(xy, heading)
        if view == "top_down":
            return self.top_down_index(xy, heading)
        raise ValueError(f"unknown view {view!r}; allowed: {', '.join(VIEWS)}")

    def render(self, view: str, xy, heading):
        """Render ``view`` ("first_person" or "top_down") at a car pose: uint8 [84, 84, 3]."""
        return self.colours(self.index(view, xy, heading))

"""Pure-JAX software rasteriser: first-person and top-down 84x84 RGB uint8 views.

No loop over pixels and no per-pixel track search. At construction,
:class:`Renderer` rasterises the track once, in NumPy, into a world-space grid
of cells (uint16): the colour *class* (asphalt stripes, centre dashes, edge
lines, kerbs, grass checker, wall panels; a function of the nearest
centreline arc length s and lateral offset p) in the low 4 bits and s's bin
(1024 a lap) above them. Per frame, each pixel's ground point is a precomputed
constant in the car frame; it is moved by the car pose to world coordinates
and looked up in the grid with one gather (nearest cell); the image is then
one gather from a small colour table (classes, their damp shades, sky rows,
wall shades). The walls' vertical extent per column is computed, not looked up.

The slippery stretch is drawn as a damp road: given ``grip_loss`` (the share
of grip the stretch takes at arc length s, the car model's own profile,
``car.patch_loss``), road pixels (asphalt, lines) are darkened by
``DAMP_DARKEN`` x that share, in steps of ``DAMP_STEP``.

First-person camera (``view="first_person"``): level, height ``cam_height``
above the ground, 90 deg horizontal field of view, horizon at row
``horizon``, and a separable foveated lens: pixel row r looks down with slope
``t_r = v / focal_v * exp(g_v |v|)`` (v = r + 0.5 - horizon), column c left
with slope ``-u / focal_h * exp(g_h |u|)`` (u = c + 0.5 - 42), ``g_v`` such
that the bottom row sees the ground ``nearest`` m ahead and ``g_h`` such that
the edge columns look 45 deg aside (a pinhole camera is g = 0). Near the
vanishing point the lens is a telephoto (the road 150-600 m ahead gets rows),
at the edges it is wide (the near road and the walls beside the car stay in
view); docs/env.md argues the choice. Every column is one ray on the ground
plane, so the first ground sample of a column that lies beyond a wall gives
that column's wall distance d; the wall (height ``wall_height``) then covers
the rows with ``-(wall_height - cam_height) / d <= t_r <= cam_height / d``.
Ground texture moves with s and p, so motion is visible. Top-down
(``view="top_down"``): ego-centred, car heading up, the car drawn as a red box.

Everything is jittable and vmappable (vmap over poses).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from rararl_jax.env import track as track_lib

VIEWS = ("first_person", "top_down")
IMAGE_SIZE = 84
#: Share of grip per damp shade: the slippery stretch is drawn in steps of 0.025 of grip.
DAMP_STEP = 0.025
#: Damp shades (shares up to DAMP_STEP * DAMP_LEVELS = 0.4; deeper is drawn as 0.4).
DAMP_LEVELS = 16
#: A damp road pixel's colour is its dry colour times (1 - DAMP_DARKEN * share).
DAMP_DARKEN = 1.5
_ARC_BITS = 10  # arc length bins per lap (a cell's high bits; its class is the low 4)

# Colour classes of the world grid.
ASPHALT_A, ASPHALT_B, EDGE, DASH, KERB_R, KERB_W, GRASS_A, GRASS_B, WALL_A, WALL_B = range(10)
_PALETTE = np.array(
    [
        [88, 88, 94], [104, 104, 110], [240, 240, 240], [235, 200, 40], [200, 30, 30],
        [235, 235, 235], [58, 135, 48], [74, 158, 60], [175, 175, 188], [128, 128, 146],
    ],
    np.uint8,
)
_ROAD = (ASPHALT_A, ASPHALT_B, EDGE, DASH)  # the classes a damp stretch darkens: classes 0-3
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
      (grid [GY, GX] uint8 classes, arc [GY, GX] float32 arc length s (m, in
      [0, length); 0 beyond the walls), origin [2] float (world xy of cell
      (0, 0)'s corner), cell size). Cells beyond the walls (and the grid
      border) are wall.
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
    arc = np.zeros(q.shape[0], np.float32)
    arc[near] = np.mod(s, float(track.length))
    return grid, arc.reshape(gy, gx), lo, cell


def lens_slopes(offset, focal, growth):
    """Ray slopes of the foveated lens: ``offset / focal * exp(growth * |offset|)``.

    Args:
      offset: pixel centres' offsets (pixels) from the optical axis, any shape.
      focal: focal length (pixels) on the axis.
      growth: exponential growth per pixel away from the axis (0: pinhole).

    Returns:
      float64 slopes (a row's tangent of the angle below the horizon, or a
      column's metres aside per metre ahead), the sign of ``offset``.
    """
    offset = np.asarray(offset, np.float64)
    return offset / focal * np.exp(growth * np.abs(offset))


class Renderer:
    """Factory of jittable renderers for one track (holds constant arrays only).

    Args:
      track: the Track.
      cell: world grid cell size (m).
      cam_height: first-person camera height (m).
      wall_height: wall height (m).
      horizon: image row of the horizon (rows above: sky/walls).
      focal_v: vertical focal length (pixels) at the horizon; a longer one
        gives the road far ahead more rows.
      nearest: ground distance (m) the bottom first-person row sees; sets
        the vertical lens's growth (None: a pinhole, ``nearest`` follows).
      focal_h: horizontal focal length (pixels) at the centre column; the
        edge columns look 45 deg aside whatever it is (42: a pinhole).
      top_down_scale: metres per pixel of the top-down view.
      wall_refine: bisection steps refining each column's wall distance.
    """

    def __init__(self, track, cell=0.5, cam_height=2.0, wall_height=4.0, horizon=30,
                 focal_v=500.0, nearest=3.0, focal_h=84.0, top_down_scale=0.75, wall_refine=4):
        n = IMAGE_SIZE
        grid, arc, origin, cell = build_class_grid(track, cell)
        if grid.max() >= 16:
            raise ValueError("colour classes must fit the cells' low 4 bits")
        self.grid_shape = grid.shape
        bins = 1 << _ARC_BITS
        arc_bin = np.minimum((arc * (bins / float(track.length))).astype(np.int64), bins - 1)
        #: Arc length (m) per arc bin: the damp shade is evaluated at a cell's bin centre.
        self._arc_per_bin = np.float32(float(track.length) / bins)
        self._cells = jnp.asarray((grid.reshape(-1) | (arc_bin.reshape(-1) << 4)).astype(np.uint16))  # [GY * GX]
        self._origin = jnp.asarray(origin, jnp.float32)
        self._inv_cell = np.float32(1.0 / cell)
        top = np.linspace(0.0, 1.0, horizon)[:, None]
        sky = ((1 - top) * np.array([105, 155, 228]) + top * np.array([195, 218, 242])).astype(np.uint8)
        wall_cols = _PALETTE[[WALL_A, WALL_B]]
        shade = 1.0 - DAMP_DARKEN * DAMP_STEP * np.arange(1, DAMP_LEVELS + 1)
        damp = (shade[:, None, None] * _PALETTE[list(_ROAD)][None]).round().astype(np.uint8).reshape(-1, 3)
        # Colour table (small, cache resident): the classes, then sky rows, wall
        # panels (light, dark base), the top-down wall, the car and the damp road
        # (level 1..DAMP_LEVELS, classes 0-3 within a level).
        table = np.concatenate([_PALETTE, sky, wall_cols, wall_cols // 2, _PALETTE_TOP[[WALL_A]],
                                np.array([[220, 20, 20]], np.uint8), damp])
        if len(table) > 256:  # rows are addressed by a uint8 index image
            raise ValueError(f"colour table has {len(table)} rows (> 256); lower horizon={horizon}")
        self._table = jnp.asarray(table.reshape(-1))
        g = len(_PALETTE)
        self._sky_idx = jnp.asarray(np.repeat(g + np.arange(horizon)[:, None], n, 1), jnp.int32)
        self._wall_idx = g + horizon  # + panel (0/1), + 2 for the dark base
        self._top_wall_idx = g + horizon + 4
        self._car_idx = g + horizon + 5
        self._damp_idx = g + horizon + 6 - len(_ROAD)  # + 4 * level + class, level >= 1
        self.horizon, self.cam_height, self.wall_height = horizon, cam_height, wall_height
        self.wall_refine = wall_refine
        self.focal_v, self.focal_h = focal_v, focal_h
        v = np.arange(n) + 0.5 - horizon  # rows' offsets from the horizon [84]
        rows_below = n - horizon - 0.5
        near = cam_height / (rows_below / focal_v) if nearest is None else nearest
        grow_v = np.log(cam_height * focal_v / (near * rows_below)) / rows_below
        trow = lens_slopes(v, focal_v, grow_v)  # down per metre ahead [84]
        u = np.arange(n) + 0.5 - n / 2.0
        ray = lens_slopes(u, focal_h, np.log(focal_h / (n / 2.0)) / (n / 2.0))  # right per metre ahead [W]
        # Ground points of floor rows: forward z [HF], left y [HF, W] (car frame).
        z = cam_height / trow[horizon:]
        self._z = jnp.asarray(z, jnp.float32)
        #: Ground distance (m) of each first-person floor row, from the horizon down: how far the view resolves.
        self.floor_distance = z
        self._ray_y = jnp.asarray(-ray, jnp.float32)  # left per metre forward [W]
        self._fx = jnp.asarray(np.repeat(z[:, None], n, 1), jnp.float32)
        self._fy = jnp.asarray(-z[:, None] * ray[None, :], jnp.float32)
        self._row_t = jnp.asarray(trow, jnp.float32)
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

    def _cell(self, idx):
        """int32 cells (class | arc bin << 4) of grid cells ``idx`` (the big-memory gather)."""
        return self._cells.at[idx].get(mode="promise_in_bounds").astype(jnp.int32)

    def _is_wall(self, idx):
        """Whether grid cells ``idx`` lie beyond a wall."""
        return (self._cell(idx) & 15) >= WALL_A

    def _damp(self, cell, grip_loss):
        """Colour-table rows of cells: their class, or its damp shade where ``grip_loss`` > 0."""
        cls = cell & 15
        if grip_loss is None:
            return cls
        # The profile per pixel at its cell's arc bin centre: elementwise, no per-env table gather
        # (a [N, bins] shade table gathered per pixel cost 3x the dry frame on XLA:CPU; this 1.6x).
        arc = ((cell >> 4).astype(jnp.float32) + 0.5) * self._arc_per_bin
        level = jnp.clip(jnp.round(grip_loss(arc) / DAMP_STEP), 0, DAMP_LEVELS).astype(jnp.int32)
        return jnp.where((cls <= DASH) & (level > 0), self._damp_idx + len(_ROAD) * level + cls, cls)

    def first_person_index(self, xy, heading, grip_loss=None):
        """Colour-table rows of the first-person view of a car at pose (xy [2], heading).

        Args:
          xy, heading: the car's pose (m, rad).
          grip_loss: optional function of arc length (m, any shape) -> the
            share of grip the slippery stretch takes there (``car.patch_loss``);
            its road is drawn damp. None: a dry road.

        Returns:
          uint8 [84, 84]; :meth:`colours` turns it into the RGB image.
        """
        cell = self._cell(self._index(xy, heading, self._fx, self._fy))  # [HF, W]
        zz = jnp.where((cell & 15) >= WALL_A, self._z[:, None], jnp.float32(1e6))
        far = jnp.min(zz, axis=0)  # [W] first wall sample along each column's ray
        near = jnp.max(jnp.where(self._z[:, None] < far[None, :], self._z[:, None], 0.0), axis=0)
        for _ in range(self.wall_refine):  # bisection on the column's ground ray
            mid = 0.5 * (near + far)
            is_wall = self._is_wall(self._index(xy, heading, mid, mid * self._ray_y))
            far = jnp.where(is_wall, mid, far)
            near = jnp.where(is_wall, near, mid)
        hit = self._cell(self._index(xy, heading, far, far * self._ray_y)) & 15
        panel = (hit == WALL_B).astype(jnp.int32)
        inv = 1.0 / far  # the wall's rows by their slopes: -(H - h) / d .. h / d, base band below (h - H / 5) / d
        top = -(self.wall_height - self.cam_height) * inv
        bottom = self.cam_height * inv
        base = (self.cam_height - 0.2 * self.wall_height) * inv
        rt = self._row_t[:, None]
        in_wall = (rt >= top[None, :]) & (rt <= bottom[None, :])  # [84, W]
        wall_idx = self._wall_idx + panel[None, :] + 2 * (rt >= base[None, :])
        full = jnp.concatenate([self._sky_idx, self._damp(cell, grip_loss)], axis=0)  # [84, W]
        return jnp.where(in_wall, wall_idx, full).astype(jnp.uint8)

    def first_person(self, xy, heading, grip_loss=None):
        """First-person view of a car at pose (xy [2], heading): uint8 [84, 84, 3] RGB."""
        return self.colours(self.first_person_index(xy, heading, grip_loss))

    def top_down_index(self, xy, heading, grip_loss=None):
        """Colour-table rows of the ego-centred top-down view: uint8 [84, 84] (``grip_loss``:
        see :meth:`first_person_index`)."""
        cell = self._cell(self._index(xy, heading, self._td_x, self._td_y))
        cls = jnp.where((cell & 15) >= WALL_A, self._top_wall_idx, self._damp(cell, grip_loss))
        return jnp.where(self._car_mask, self._car_idx, cls).astype(jnp.uint8)

    def top_down(self, xy, heading, grip_loss=None):
        """Ego-centred top-down view (car heading up, ~63 m wide): uint8 [84, 84, 3] RGB."""
        return self.colours(self.top_down_index(xy, heading, grip_loss))

    def index(self, view: str, xy, heading, grip_loss=None):
        """Colour-table rows (uint8 [84, 84]) of ``view`` at a car pose; see :meth:`colours`
        and, for ``grip_loss``, :meth:`first_person_index`."""
        if view == "first_person":
            return self.first_person_index(xy, heading, grip_loss)
        if view == "top_down":
            return self.top_down_index(xy, heading, grip_loss)
        raise ValueError(f"unknown view {view!r}; allowed: {', '.join(VIEWS)}")

    def render(self, view: str, xy, heading, grip_loss=None):
        """Render ``view`` ("first_person" or "top_down") at a car pose: uint8 [84, 84, 3]."""
        return self.colours(self.index(view, xy, heading, grip_loss))

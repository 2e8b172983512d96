"""Closed-track geometry as data: centreline polyline, width, walls, projection.

A track is built once, in NumPy, from a list of primitive pieces (straights and
circular arcs, each ``(length_m, curvature_1_per_m)``), integrated from the
origin and resampled at a uniform arc-length spacing. The result is a
:class:`Track` pytree of dense points, tangent angles and curvatures with a
static point count, so it can be closed over or passed into jitted code.

Conventions: world frame x east / y north, metres. The centreline runs
counter-clockwise for the built-in tracks. The signed lateral offset ``p`` is
positive to the LEFT of the road direction (``p = cross(tangent, xy - c)``).
Road edges are at ``|p| = width / 2``; walls at ``|p| = width / 2 + wall_margin``.

Built-in tracks (``TRACK_NAMES``):

* ``michigan``: D-shaped oval, ~3.2 km. An 800 m back straight, two 160 deg
  turns of radius 250 m, and a front stretch made of two 150 m straights joined
  by a gentle 40 deg arc of radius ~1 km (the "D").
* ``oval``: a plain 1.43 km oval, two 400 m straights and two 180 deg turns of
  radius 100 m (tight enough that the grip limit forces braking).
* ``road``: a 2.2 km road course with hairpins, chicane-like kinks and right
  turns, radii 40-150 m.
"""

from __future__ import annotations

import functools

import flax.struct
import jax.numpy as jnp
import numpy as np

TRACK_NAMES = ("michigan", "oval", "road")
#: Half-width (m) of the tent over which :attr:`Track.curvature_peak` looks for the sharpest bend.
PEAK_WINDOW_M = 25.0


@flax.struct.dataclass
class Track:
    """Dense, uniformly resampled closed centreline (a pytree).

    Attributes:
      points: [N, 2] float32 centreline points (metres), point i at arc length i*ds.
      tangent: [N, 2] float32 unit tangents at the points.
      angle: [N] float32 tangent (road direction) angle, radians.
      curvature: [N] float32 signed curvature (1/m, positive = left turn).
      curvature_peak: [N] float32 the sharpest bend near point i, tent-weighted:
        the signed curvature ``k(s_i + x)`` of largest ``|k(s_i + x)| (1 - |x| / W)``
        over ``|x| < W = PEAK_WINDOW_M``, times that weight. Samples every ``W``
        metres miss no bend between them, and a bend that starts between two
        samples shows in the nearer one scaled by how close it is, so the
        distance to it is seen to the metre, not to the spacing.
      length: float32 scalar, total arc length (metres).
      ds: float32 scalar, spacing between points (metres).
      width: float32 scalar road width w (metres).
      wall_margin: float32 scalar distance from road edge to wall (metres).
      name: static track name.
    """

    points: jnp.ndarray
    tangent: jnp.ndarray
    angle: jnp.ndarray
    curvature: jnp.ndarray
    curvature_peak: jnp.ndarray
    length: jnp.ndarray
    ds: jnp.ndarray
    width: jnp.ndarray
    wall_margin: jnp.ndarray
    name: str = flax.struct.field(pytree_node=False, default="")

    @property
    def num_points(self) -> int:
        """Static number of centreline points N."""
        return self.points.shape[0]

    @property
    def wall_offset(self):
        """|p| of the walls: width / 2 + wall_margin."""
        return 0.5 * self.width + self.wall_margin


def _arc(radius: float, degrees: float) -> tuple[float, float]:
    """A left (degrees > 0) or right (degrees < 0) arc as (length, curvature)."""
    ang = np.deg2rad(abs(degrees))
    return radius * ang, float(np.sign(degrees)) / radius


def _pieces(name: str) -> list[tuple[float, float]]:
    """Primitive pieces (length m, curvature 1/m) of a built-in track."""
    if name == "michigan":
        phi = np.deg2rad(160.0)
        back, turn_r, front_straight = 800.0, 250.0, 150.0
        # Symmetric D: the front arc is centred on the x = 0 axis, which closes
        # the loop exactly: its radius follows from the end of the straight.
        qx = back / 2 + turn_r * np.sin(phi) + front_straight * np.cos(phi)
        front_r = qx / np.sin(phi)
        return [
            (back, 0.0),
            _arc(turn_r, 160.0),
            (front_straight, 0.0),
            _arc(front_r, 40.0),
            (front_straight, 0.0),
            _arc(turn_r, 160.0),
        ]
    if name == "oval":
        return [(400.0, 0.0), _arc(100.0, 180.0), (400.0, 0.0), _arc(100.0, 180.0)]
    if name == "road":
        return [
            (300.0, 0.0),
            _arc(60.0, 90.0),
            (680.0, 0.0),
            _arc(40.0, 180.0),
            (100.0, 0.0),
            _arc(80.0, -90.0),
            (180.0, 0.0),
            _arc(50.0, 90.0),
            (150.0, 0.0),
            _arc(150.0, -45.0),
            _arc(100.0, 45.0),
            (None, 0.0),  # closing straight and 90 deg arc, solved below
            (None, None),
        ]
    raise ValueError(f"unknown track {name!r}; allowed: {', '.join(TRACK_NAMES)}")


def _integrate(pieces, step: float = 0.05):
    """Integrate (length, curvature) pieces from the origin; fine dense samples."""
    xs, ys, hs, ks = [0.0], [0.0], [0.0], []
    x = y = h = 0.0
    for length, kappa in pieces:
        n = max(1, int(np.ceil(length / step)))
        d = length / n
        for _ in range(n):
            hm = h + 0.5 * kappa * d
            x += d * np.cos(hm)
            y += d * np.sin(hm)
            h += kappa * d
            xs.append(x)
            ys.append(y)
            hs.append(h)
            ks.append(kappa)
    return np.array(xs), np.array(ys), np.array(hs), np.array(ks)


def _close_road(pieces):
    """Solve the closing straight length and final arc radius of ``road``.

    The last two pieces are a straight of unknown length and a 90 deg left arc
    of unknown radius; both follow from the end pose of the other pieces.
    """
    xs, ys, hs, _ = _integrate(pieces[:-2], step=0.5)
    x, y, h = xs[-1], ys[-1], hs[-1]
    # Remaining heading change must bring h to 2*pi: this arc turns 90 deg.
    assert abs((2 * np.pi - h) - np.pi / 2) < 1e-6, h
    # End heading of the straight is h; after a left 90 deg arc of radius r we
    # reach heading 2*pi (east) at the origin. Arc: displacement
    # r*(sin(h2)-sin(h), -cos(h2)+cos(h)) with h2 = h + pi/2.
    c, s = np.cos(h), np.sin(h)
    h2 = h + np.pi / 2
    ax, ay = np.sin(h2) - s, -np.cos(h2) + c
    # Solve [c ax; s ay] [L r]^T = -[x y]^T.
    length, radius = np.linalg.solve(np.array([[c, ax], [s, ay]]), -np.array([x, y]))
    if length <= 0 or radius <= 0:
        raise AssertionError("road track does not close")
    return pieces[:-2] + [(float(length), 0.0), _arc(float(radius), 90.0)]


@functools.lru_cache(maxsize=None)
def track_geometry(name: str, spacing: float = 2.0):
    """NumPy geometry of a built-in track (cached).

    Args:
      name: one of TRACK_NAMES.
      spacing: target distance between resampled points (metres).

    Returns:
      dict of float64 arrays: points [N, 2], angle [N], curvature [N], and
      floats length, ds.
    """
    pieces = _pieces(name)
    if any(p[0] is None for p in pieces):
        pieces = _close_road(pieces)
    xs, ys, hs, ks = _integrate(pieces)
    closure = np.hypot(xs[-1] - xs[0], ys[-1] - ys[0])
    if closure > 0.05 or abs(hs[-1] - 2 * np.pi) > 1e-6:
        raise AssertionError(f"track {name} does not close: gap {closure:.3f} m")
    seg = np.hypot(np.diff(xs), np.diff(ys))
    s_fine = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s_fine[-1])
    n = int(round(length / spacing))
    ds = length / n
    s = np.arange(n) * ds
    px = np.interp(s, s_fine, xs)
    py = np.interp(s, s_fine, ys)
    ang = np.interp(s, s_fine, hs)
    # Curvature of the pieces, sampled at the middle of each fine step.
    kap = np.interp(s, 0.5 * (s_fine[1:] + s_fine[:-1]), ks)
    return {
        "points": np.stack([px, py], -1),
        "angle": np.mod(ang + np.pi, 2 * np.pi) - np.pi,
        "curvature": kap,
        "length": length,
        "ds": ds,
    }


def _tent_peak(curvature: np.ndarray, ds: float, half_width: float) -> np.ndarray:
    """For each point i, ``w_j k[i + j]`` of largest magnitude over ``|j| < half_width / ds``
    (wrapped), with the tent weight ``w_j = 1 - |j| ds / half_width``."""
    n = max(1, int(round(half_width / ds)))
    j = np.arange(-n + 1, n)
    shifts = np.stack([np.roll(curvature, -int(o)) for o in j]) * (1.0 - np.abs(j) / n)[:, None]
    return np.take_along_axis(shifts, np.argmax(np.abs(shifts), axis=0)[None], axis=0)[0]


def get_track(name: str = "michigan", width: float = 10.0, wall_margin: float = 1.0) -> Track:
    """Build a built-in :class:`Track` by name.

    Args:
      name: one of TRACK_NAMES ("michigan", "oval", "road").
      width: road width w in metres.
      wall_margin: distance from each road edge to its wall, metres.

    Returns:
      The Track pytree.

    Raises:
      ValueError: unknown name or non-positive width / margin.
    """
    if name not in TRACK_NAMES:
        raise ValueError(f"unknown track {name!r}; allowed: {', '.join(TRACK_NAMES)}")
    if width <= 0 or wall_margin <= 0:
        raise ValueError(f"width and wall_margin must be > 0, got {width}, {wall_margin}")
    g = track_geometry(name)
    ang = g["angle"]
    return Track(
        points=jnp.asarray(g["points"], jnp.float32),
        tangent=jnp.asarray(np.stack([np.cos(ang), np.sin(ang)], -1), jnp.float32),
        angle=jnp.asarray(ang, jnp.float32),
        curvature=jnp.asarray(g["curvature"], jnp.float32),
        curvature_peak=jnp.asarray(_tent_peak(g["curvature"], g["ds"], PEAK_WINDOW_M), jnp.float32),
        length=jnp.float32(g["length"]),
        ds=jnp.float32(g["ds"]),
        width=jnp.float32(width),
        wall_margin=jnp.float32(wall_margin),
        name=name,
    )


def wrap_periodic(x, period):
    """``jnp.mod(x, period)`` for ``x`` in ``[-period, 2 * period)``: the same value, bit for bit.

    One compare and one add or subtract (exact there: Sterbenz's lemma for the
    subtraction, and ``jnp.mod`` adds ``period`` to a negative remainder the
    same way). ``jnp.mod`` on floats is a remainder that XLA:CPU computes with a
    scalar ``fmodf`` call per element; the env's step wraps a few dozen values
    per car, so this is a tenth of its time (docs/performance.md). Integers
    (indices) take the same path: no integer division. Outside the range the
    result is outside ``[0, period)``; every caller stays inside it (an arc
    length on the track plus less than one track length).
    """
    return jnp.where(x >= period, x - period, jnp.where(x < 0, x + period, x))


def _project_candidates(track: Track, xy, idx):
    """Project xy on the segments (i-1, i) and (i, i+1) around point index idx."""
    n = track.num_points
    best = None
    for a_i, b_i in (wrap_periodic(idx - 1, n), idx), (idx, wrap_periodic(idx + 1, n)):
        a, b = track.points[a_i], track.points[b_i]
        ab = b - a
        seg_len = jnp.linalg.norm(ab)
        t = jnp.clip(jnp.dot(xy - a, ab) / (seg_len**2), 0.0, 1.0)
        c = a + t * ab
        tan = ab / seg_len
        d = xy - c
        dist2 = jnp.sum(d * d)
        p = tan[0] * d[1] - tan[1] * d[0]
        s = a_i * track.ds + t * track.ds
        ang = jnp.arctan2(tan[1], tan[0])
        cand = (dist2, s, p, ang)
        if best is None:
            best = cand
        else:
            pick = cand[0] < best[0]
            best = tuple(jnp.where(pick, c_, b_) for c_, b_ in zip(cand, best))
    _, s, p, ang = best
    return wrap_periodic(s, track.length), p, ang


def project(track: Track, xy):
    """Project a world point on the centreline by a global nearest-point search.

    Args:
      track: the Track.
      xy: [2] float32 world position.

    Returns:
      (s, p, road_angle): arc length of the projection in [0, length), signed
      lateral offset (positive left of the road direction) and road direction
      angle (radians), all float32 scalars.
    """
    d2 = jnp.sum((track.points - xy) ** 2, axis=-1)
    return _project_candidates(track, xy, jnp.argmin(d2))


def project_local(track: Track, xy, s_hint, window: int = 8):
    """Like :func:`project`, but only searches ``window`` points around s_hint.

    Valid while the car moves less than ~``window * ds`` metres from the point
    at ``s_hint`` (2 m spacing: 16 m), which holds for one control step: at the
    90 m/s speed cap a 0.1 s step covers 9 m (tests/test_env_track.py checks
    the answer against the global search after full-speed steps). The search
    is most of a car step's cost, so the window is no wider than that.

    Args:
      track: the Track.
      xy: [2] world position.
      s_hint: arc length near the answer (e.g. the previous step's s).
      window: half-width of the searched index window (static).

    Returns:
      (s, p, road_angle) as in :func:`project`.
    """
    n = track.num_points
    centre = jnp.round(s_hint / track.ds).astype(jnp.int32)
    idx = wrap_periodic(centre + jnp.arange(-window, window + 1), n)
    d2 = jnp.sum((track.points[idx] - xy) ** 2, axis=-1)
    return _project_candidates(track, xy, idx[jnp.argmin(d2)])


def point_at(track: Track, s, p=0.0):
    """World point at arc length s and lateral offset p (linear interpolation).

    Args:
      track: the Track.
      s: arc length (any real; wrapped).
      p: signed lateral offset (positive left).

    Returns:
      (xy [2], road_angle) float32.
    """
    n = track.num_points
    u = jnp.mod(s, track.length) / track.ds
    i0 = jnp.floor(u).astype(jnp.int32) % n
    i1 = (i0 + 1) % n
    f = u - jnp.floor(u)
    c = (1 - f) * track.points[i0] + f * track.points[i1]
    ab = track.points[i1] - track.points[i0]
    tan = ab / jnp.linalg.norm(ab)
    normal = jnp.stack([-tan[1], tan[0]])
    return c + p * normal, jnp.arctan2(tan[1], tan[0])


def _nearest_point(track: Track, s):
    """Index of the track point nearest arc length s in [-length, 2 length) (wrapped; s may be an array)."""
    return wrap_periodic(jnp.round(wrap_periodic(s, track.length) / track.ds).astype(jnp.int32), track.num_points)


def curvature_at(track: Track, s):
    """Signed curvature (1/m) at arc length s (nearest point; s in [-length, 2 length), any shape)."""
    return track.curvature[_nearest_point(track, s)]


def peak_curvature_at(track: Track, s):
    """:attr:`Track.curvature_peak` at arc length s (1/m, nearest point; s in [-length, 2 length), any shape)."""
    return track.curvature_peak[_nearest_point(track, s)]


def wrap_ds(track: Track, ds):
    """Wrap an arc-length difference in [-1.5 length, 1.5 length) into [-length / 2, length / 2)."""
    half = 0.5 * track.length
    return wrap_periodic(ds + half, track.length) - half

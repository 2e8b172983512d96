"""The pixel views as pictures: docs/img/env_first_person.png, env_top_down.png and env_view_lens.png.

    python benchmarks/view_images.py [--out docs/img]

* ``env_first_person.png``, ``env_top_down.png``: the car on michigan's back
  straight (s = 300 m, on the centreline), the slippery stretch centred 120 m
  ahead at depth 0.3 (the deepest an episode draws), 4x nearest-neighbour.
* ``env_view_lens.png``: first-person frames, 3x: the old pinhole camera
  (focal 63, focal_h 42) against the lens the env uses, 150 m and 300 m
  before the end of the back straight (the bend at s = 800 m), dry; and the
  same pose with the stretch drawn (tests/test_env_render_view.py counts
  the rows that differ, textures merged).

Each file is rewritten; the script prints what it wrote.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import rararl_jax  # noqa: F401  (XLA options)
from rararl_jax.env import car as car_lib
from rararl_jax.env import get_track, make_env
from rararl_jax.env import render as render_lib
from rararl_jax.env import track as track_lib

BEND = 800.0  # michigan's back straight ends here


def pose(track, s, p=0.0):
    xy, road = track_lib.point_at(track, float(s), float(p))
    return xy, road


def wet_fn(env, centre, depth):
    patch = jnp.asarray([centre, depth], jnp.float32)
    return lambda s: car_lib.patch_loss(env.params, env.track, patch, s)


def upscale(img, k):
    return np.repeat(np.repeat(np.asarray(img), k, 0), k, 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs/img", help="folder for the PNGs (default docs/img)")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env("michigan", obs_type="pixels")
    r, tr = env.renderer, env.track
    wet = wet_fn(env, 420.0, 0.3)
    for view, name in (("first_person", "env_first_person.png"), ("top_down", "env_top_down.png")):
        Image.fromarray(upscale(r.render(view, *pose(tr, 300.0), wet), 4)).save(out / name)
        print(f"wrote {out / name}")

    old = render_lib.Renderer(tr, focal_v=63.0, nearest=None, focal_h=42.0)
    panels = []
    for label, rend in (("old pinhole (focal 63)", old), ("this lens (focal 500, foveated)", r)):
        near_bend = np.asarray(rend.first_person_index(*pose(tr, BEND - 150.0)))
        far_bend = np.asarray(rend.first_person_index(*pose(tr, BEND - 300.0)))
        panels.append((f"{label}\n150 m before the bend", rend.colours(near_bend)))
        panels.append((f"{label}\n300 m before the bend", rend.colours(far_bend)))
    panels.append(("this lens, 150 m before the bend,\nslippery stretch (depth 0.3) 120 m ahead",
                   r.first_person(*pose(tr, BEND - 150.0), wet_fn(env, BEND - 30.0, 0.3))))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 3.6))
    for ax, (title, img) in zip(axes, panels):
        ax.imshow(np.asarray(img), interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out / "env_view_lens.png", dpi=100)
    print(f"wrote {out / 'env_view_lens.png'}")
    distances = ", ".join(f"{d:.0f}" for d in r.floor_distance[:8])
    print(f"floor rows from the horizon down (m): {distances}, ... {r.floor_distance[-1]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

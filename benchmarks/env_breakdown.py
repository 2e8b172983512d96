"""Where a pixel env step's time goes (run by hand): AutoReset step, plain step, rendering alone.

N = 256 envs, one jitted ``lax.scan`` of 16 steps, random actions, ``michigan``,
first-person pixels; best of ``--repeats`` timed calls after a warm-up. The
stepped rows use ``env_speed.jax_steps_per_second``; the renderer row draws
the start poses (shifted a little each step) in the same scan layout, XOR-ing
every frame into a carried image so that no pixel can be optimised away.

    python benchmarks/env_breakdown.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import rararl_jax  # rararl_jax.jit: jax.jit with the project's XLA:CPU options
import jax
import jax.numpy as jnp
import numpy as np

from env_speed import jax_steps_per_second
from rararl_jax.env import make_env

N, T = 256, 16


def render_frames_per_second(repeats: int) -> float:
    """Best-of-``repeats`` first-person frames/s of N poses per step, in one jitted scan."""
    env = make_env("michigan", obs_type="pixels")
    renderer = env.renderer
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), N))
    xy, heading = state.pipeline_state.car.xy, state.pipeline_state.car.heading

    @rararl_jax.jit
    def run(xy, heading):
        # Every pixel feeds the carried XOR, so XLA cannot drop any of the rendering.
        def body(carry, _):
            shift, acc = carry
            img = jax.vmap(renderer.first_person)(xy + shift, heading)
            return (shift + 0.1, acc ^ img), None
        acc = jnp.zeros((N, 84, 84, 3), jnp.uint8)
        return jax.lax.scan(body, (jnp.zeros(2), acc), None, length=T)[0][1]

    jax.block_until_ready(run(xy, heading))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(xy, heading))
        best = min(best, time.perf_counter() - t0)
    return N * T / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    for name, auto in (("AutoReset(env).step", True), ("plain env.step", False)):
        print(f"{name}, pixels, N={N}: {jax_steps_per_second('pixels', N, T, args.repeats, auto_reset=auto):,.0f} "
              "steps/s", flush=True)
    print(f"renderer alone, N={N}: {render_frames_per_second(args.repeats):,.0f} frames/s")


if __name__ == "__main__":
    main()

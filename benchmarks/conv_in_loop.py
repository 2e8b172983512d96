"""Pixel DQN update inside ``lax.scan`` vs standalone, per conv formulation.

XLA:CPU runs a convolution inside a while-loop body (``lax.scan``,
``lax.fori_loop``, ...) much slower than the same convolution at the top
level of a jitted computation, which is where the trainer's updates live (an
inner scan of updates under ``lax.cond`` inside the outer chunk scan). This
script times, for each ``EnsembleQNetwork(conv_impl=...)`` (Nature torso,
k = 10, batch 32, the real :func:`rararl_jax.agent.update` with Adam and
:func:`rararl_jax.agent.bootstrap_mask`, a random uint8 batch):

  standalone  N separate calls of a jitted single update;
  scan        one jitted ``lax.scan`` of N updates;
  scan_unroll the same with ``unroll=True`` (loop removed by XLA);
  cond_scan   ``lax.scan`` (2 steps) of ``lax.cond(pred, scan of N updates)``,
              the trainer's layout (pred is traced and always true);
  cond_scan_unroll  the same with the inner scan ``unroll=True`` (the outer
              scan is still a loop).

Variants are compiled first, then timed interleaved (round-robin over
``--reps`` rounds) so load from other jobs hits them alike; the best round
of each is printed as updates/s.

    python benchmarks/conv_in_loop.py [--n 4] [--reps 3] [--impls lax,dot]
                                      [--modes standalone,scan,scan_unroll,cond_scan,cond_scan_unroll]

Programs are compiled with ``rararl_jax.jit`` (the project's XLA:CPU options;
``RARARL_NO_XLA_FLAGS=1`` or your own ``XLA_FLAGS`` replace them); run the
script once per flag setting to compare flags.
"""

from __future__ import annotations

import argparse
import os
import time

import rararl_jax  # rararl_jax.jit: jax.jit with the project's XLA:CPU options
import jax
import jax.numpy as jnp

from rararl_jax.agent import (
    EnsembleQNetwork, Transition, bootstrap_mask, init_agent, make_optimizer, update,
)

B, K, A = 32, 10, 9
OUTER = 2  # outer scan length of the cond_scan mode


def _make(impl: str, mode: str, n: int):
    """Returns ``(run, updates_per_run)``; ``run()`` blocks until done."""
    net = EnsembleQNetwork(K, A, torso="nature", conv_impl=impl)
    opt = make_optimizer(1e-4)
    obs = jax.random.randint(jax.random.key(0), (B, 84, 84, 12), 0, 256).astype(jnp.uint8)
    batch = Transition(obs=obs, action=jnp.arange(B, dtype=jnp.int32) % A, ret=jnp.ones(B),
                       discount=jnp.full(B, 0.99), next_obs=obs[::-1], done=jnp.zeros(B, bool))
    agent = init_agent(jax.random.key(1), net, obs[:1], opt)

    def one(ag, key, batch):
        ag, info = update(ag, batch, bootstrap_mask(key, B, K, 1.0, 5), net.apply, opt)
        return ag, info["loss"]

    def inner(ag, key, batch, unroll=1):
        return jax.lax.scan(lambda a, k: one(a, k, batch), ag, jax.random.split(key, n),
                            unroll=unroll)

    state = {"ag": agent, "key": jax.random.key(2)}
    if mode == "standalone":
        f = rararl_jax.jit(one, donate_argnums=0)
        per = n
    elif mode in ("scan", "scan_unroll"):
        f = rararl_jax.jit(lambda ag, key, batch: inner(ag, key, batch, unroll=(mode == "scan_unroll")),
                           donate_argnums=0)
        per = n
    elif mode in ("cond_scan", "cond_scan_unroll"):
        unroll = mode == "cond_scan_unroll"

        def outer(ag, key, batch, preds):
            def body(a, xs):
                k, p = xs
                a = jax.lax.cond(p, lambda a: inner(a, k, batch, unroll)[0], lambda a: a, a)
                return a, None
            return jax.lax.scan(body, ag, (jax.random.split(key, OUTER), preds))[0], None
        preds = jnp.ones(OUTER, bool)
        f0 = rararl_jax.jit(outer, donate_argnums=0)
        f = lambda ag, key, batch: f0(ag, key, batch, preds)  # noqa: E731
        per = OUTER * n
    else:
        raise ValueError(mode)

    def run():
        calls = n if mode == "standalone" else 1
        for _ in range(calls):
            state["key"], k = jax.random.split(state["key"])
            state["ag"], _ = f(state["ag"], k, batch)
        jax.block_until_ready(state["ag"])

    return run, per


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=4, help="updates per scan / standalone block")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--impls", default="lax,dot")
    ap.add_argument("--modes", default="standalone,scan,scan_unroll,cond_scan,cond_scan_unroll")
    args = ap.parse_args()
    print(f"jax {jax.__version__} {jax.default_backend()}  {rararl_jax._xla.describe()}")
    print(f"load average: {os.getloadavg()}")
    cases = {}
    for impl in args.impls.split(","):
        for mode in args.modes.split(","):
            t0 = time.perf_counter()
            run, per = _make(impl, mode, args.n)
            run()  # compile + warm up
            cases[(impl, mode)] = (run, per)
            print(f"  compiled+warm {impl:7s} {mode:12s} {time.perf_counter() - t0:6.1f} s", flush=True)
    best = {c: 0.0 for c in cases}
    for r in range(args.reps):
        for c, (run, per) in cases.items():
            t0 = time.perf_counter()
            run()
            best[c] = max(best[c], per / (time.perf_counter() - t0))
        print(f"  round {r + 1}/{args.reps} done, load {os.getloadavg()[0]:.2f}", flush=True)
    modes = args.modes.split(",")
    print("\nupdates/s (best of rounds), batch 32, k = 10\n")
    print("| conv_impl | " + " | ".join(modes) + " |")
    print("|---|" + "---:|" * len(modes))
    for impl in args.impls.split(","):
        print(f"| {impl} | " + " | ".join(f"{best[(impl, m)]:.1f}" for m in modes) + " |")
    print(f"\nload average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()

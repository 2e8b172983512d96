"""A/B of the project's XLA:CPU option (``rararl_jax._xla``): on against plain ``jax.jit`` (off).

For the scanned pixel and state updates (8 per jitted ``lax.scan``, batch 32,
k = 10) and ``train_chunk`` of ``bsdqnadvriskaverse`` (the ``train_speed.py``
configs, state and pixels, N = 16), both programs are compiled first, then
timed blocks alternate on/off (the order flips every round), so load drift
hits both alike. Prints the best and median block for each, per second of
wall time and per second of this process's CPU time; on a shared machine,
pin it to one core (``taskset -c 1``) and read the CPU-time rows.

    python benchmarks/xla_option.py [--rounds 8] [--cases pixel_update,state_update,train_state,train_pixels]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # train_speed beside this file

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jaxlib  # noqa: E402

import train_speed  # noqa: E402
from rararl_jax import _xla  # noqa: E402
from rararl_jax.agent import (  # noqa: E402
    EnsembleQNetwork, Transition, bootstrap_mask, init_agent, make_optimizer, update,
)
from rararl_jax.train import build_env, make_train  # noqa: E402

OPTION = {_xla._FLAG: _xla._VALUE}
B, K, A, SCAN = 32, 10, 9, 8


def _load() -> float:
    return os.getloadavg()[0]


def _alternate(run: dict, rounds: int) -> tuple[dict, dict]:
    """Time ``run[k]() -> units`` for k in on/off, alternating; units per wall and per CPU second."""
    wall, cpu = {k: [] for k in run}, {k: [] for k in run}
    for r in range(rounds):
        for k in (("on", "off") if r % 2 == 0 else ("off", "on")):
            t0, c0 = time.perf_counter(), time.process_time()
            units = run[k]()
            wall[k].append(units / (time.perf_counter() - t0))
            cpu[k].append(units / (time.process_time() - c0))
    return wall, cpu


def _report(name: str, unit: str, wall: dict, cpu: dict) -> None:
    for label, res in (("wall", wall), ("CPU", cpu)):
        on, off = res["on"], res["off"]
        print(f"{name:22s} per {label:4s} s: on best {max(on):8.1f} median {statistics.median(on):8.1f} | "
              f"off best {max(off):8.1f} median {statistics.median(off):8.1f} {unit} | on/off best "
              f"{max(on) / max(off):.3f} median {statistics.median(on) / statistics.median(off):.3f} | "
              f"load {_load():.1f}", flush=True)


def update_case(pixels: bool, rounds: int) -> None:
    """One agent's update, SCAN of them on different batches per jitted call."""
    if pixels:
        net = EnsembleQNetwork(K, A, torso="nature")
        obs = jax.random.randint(jax.random.key(0), (SCAN, B, 84, 84, 12), 0, 256).astype(jnp.uint8)
    else:
        net = EnsembleQNetwork(K, A, torso="mlp")
        obs = jax.random.normal(jax.random.key(0), (SCAN, B, 16))
    opt = make_optimizer(1e-4)
    agent = init_agent(jax.random.key(1), net, obs[0][:1], opt)
    data = Transition(obs=obs, action=jnp.broadcast_to(jnp.arange(B, dtype=jnp.int32) % A, (SCAN, B)),
                      ret=jnp.ones((SCAN, B)), discount=jnp.full((SCAN, B), 0.99),
                      next_obs=jnp.roll(obs, 1, axis=0), done=jnp.zeros((SCAN, B), bool))

    def step(agent, data, key):
        def body(agent, xs):
            batch, k = xs
            return update(agent, batch, bootstrap_mask(k, B, K, 1.0, 5), net.apply, opt)[0], None

        return jax.lax.scan(body, agent, (data, jax.random.split(key, SCAN)))[0]

    fns = {"on": jax.jit(step, compiler_options=OPTION), "off": jax.jit(step)}
    agents = {k: jax.block_until_ready(fn(agent, data, jax.random.key(2))) for k, fn in fns.items()}
    calls = 2 if pixels else 40

    def runner(k):
        def run():
            for i in range(calls):
                agents[k] = fns[k](agents[k], data, jax.random.key(i))
            jax.block_until_ready(agents[k])
            return calls * SCAN
        return run

    _report(f"{'pixel' if pixels else 'state'} update", "updates/s", *_alternate({k: runner(k) for k in fns}, rounds))


def train_case(obs: str, rounds: int) -> None:
    """``train_chunk`` past learning_starts, both agents acting and learning (train_speed.py's config)."""
    cfg = train_speed.make_config(obs, 16, 1024 if obs == "state" else 64, False, [])
    if obs == "pixels":
        build_env(cfg).renderer
    fns = make_train(cfg)
    states, chunks = {}, {}
    for k, opts in (("on", OPTION), ("off", None)):
        state = jax.jit(fns.init)(jax.random.key(cfg.seed))
        chunks[k] = jax.jit(fns.train_chunk, donate_argnums=0, compiler_options=opts).lower(state).compile()
        while True:
            state, _ = chunks[k](state)
            if int(state.counters.env_steps) > cfg.train.learning_starts:
                break
        states[k] = jax.block_until_ready(state)
    per_block = 2 if obs == "state" else 1

    def runner(k):
        def run():
            s0 = int(states[k].counters.env_steps)
            for _ in range(per_block):
                states[k], _ = chunks[k](states[k])
            return int(jax.block_until_ready(states[k]).counters.env_steps) - s0
        return run

    _report(f"train {obs} N=16", "steps/s", *_alternate({k: runner(k) for k in chunks}, rounds))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--cases", default="pixel_update,state_update,train_state,train_pixels")
    args = ap.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}  python {sys.version.split()[0]}, "
          f"jax {jax.__version__}, jaxlib {jaxlib.__version__}, {len(os.sched_getaffinity(0))} CPUs usable, "
          f"load avg {' '.join(f'{x:.2f}' for x in os.getloadavg())}; option {OPTION}", flush=True)
    cases = {
        "pixel_update": lambda: update_case(True, args.rounds),
        "state_update": lambda: update_case(False, args.rounds),
        "train_state": lambda: train_case("state", args.rounds),
        "train_pixels": lambda: train_case("pixels", args.rounds),
    }
    for name in args.cases.split(","):
        cases[name]()
    print(f"done {time.strftime('%H:%M:%S UTC', time.gmtime())}, load avg "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

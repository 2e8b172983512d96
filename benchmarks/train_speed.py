"""End-to-end training speed: ``rararl_jax.train`` (one jitted scan) vs a PyTorch loop.

For ``bsdqnadvriskaverse`` (learned risk-seeking adversary, risk-averse
protagonist) this prints env steps/s of the whole training loop -- acting,
env step, replay write, updates of *both* agents, target syncs -- for
``make_train(config).train_chunk`` and, in the same run, for the conventional
Python-loop PyTorch + NumPy implementation in ``benchmarks/torch_reference.py``
(same algorithm and sizes, same N parallel envs; its env is the project's JAX
env, single-env ``step`` jitted and called per env per step with
``jax.device_get``).

Every case runs with ``schedule.xi=0`` (the adversary takes one turn in 11
from the start) and ``train.learning_starts`` set just past the point where
the adversary has a batch of sampleable steps, so that in the timed window
both agents act and learn in every due iteration. Timed windows start after
warm-up: for JAX after compiling (reported separately, with the init time)
and after running chunks until ``learning_starts``; the torch loop likewise
runs until ``learning_starts`` before it is timed.

    python benchmarks/train_speed.py              # state N=1, N=16; pixels N=16 (~10 min on 2 cores)
    python benchmarks/train_speed.py --quick      # tiny smoke version (< 1 min)
    python benchmarks/train_speed.py --cases state:16 --state-steps 4096

Scales: state cases use the ``cpu`` preset (MLP 128-128, Dense 256, replay
50k), pixel cases the ``paper`` preset (Nature torso, Dense 512, replay 100k);
both with k = 10 heads, batch 32, one update per agent per 4 env steps.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # torch_reference, _machine beside this file

import rararl_jax  # noqa: E402  (rararl_jax.jit: the project's XLA:CPU options)
import jax  # noqa: E402

from rararl_jax.config import load_config  # noqa: E402
from rararl_jax.build import build_env  # noqa: E402
from rararl_jax.train import make_train  # noqa: E402
from _machine import load_avg as _load  # noqa: E402

CONFIG = "bsdqnadvriskaverse"


def _learning_starts(cfg) -> int:
    """Env steps after which the adversary (1 turn in m + n) has a batch of valid steps."""
    n, s, b = cfg.env.num_envs, cfg.schedule, cfg.train.batch_size
    iters = (s.m + s.n) * math.ceil(b / (n * s.n)) + cfg.horizon + 2
    return iters * n


def make_config(obs: str, n: int, chunk_steps: int, quick: bool, extra: list[str]):
    scale = "smoke" if quick else ("paper" if obs == "pixels" else "cpu")
    over = [f"env.obs_type={obs}", f"env.num_envs={n}", "schedule.xi=0",
            f"train.chunk_steps={chunk_steps}"]
    if quick and obs == "pixels":
        over += ["train.replay_capacity=2000"]
    cfg = load_config(CONFIG, scale, over + list(extra))
    ls = _learning_starts(cfg)
    return load_config(CONFIG, scale, over + [f"train.learning_starts={ls}"] + list(extra))


def bench_jax(cfg, timed_chunks: int) -> dict:
    """Compile, warm up to learning_starts, then time ``timed_chunks`` chunks."""
    if cfg.env.obs_type == "pixels":
        # The renderer is built lazily and cached per track; before commit cc1e377 building
        # it first inside make_train's eval_shape trace failed. Building it eagerly is harmless.
        build_env(cfg).renderer
    fns = make_train(cfg)
    t0 = time.perf_counter()
    state = rararl_jax.jit(fns.init)(jax.random.key(cfg.seed))
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    chunk = rararl_jax.jit(fns.train_chunk, donate_argnums=0).lower(state).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    warm_chunks = 0
    while int(state.counters.env_steps) < cfg.train.learning_starts or warm_chunks == 0:
        state, _ = chunk(state)
        jax.block_until_ready(state)
        warm_chunks += 1
    warm_s = time.perf_counter() - t0
    s0 = int(state.counters.env_steps)
    updates = lambda st, name: int(st.agents[name].num_updates) if name in st.agents else 0  # noqa: E731
    u0 = (updates(state, "protagonist"), updates(state, "adversary"))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(timed_chunks):
        state, metrics = chunk(state)
    jax.block_until_ready(state)
    dt, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    steps = int(state.counters.env_steps) - s0
    out = {"steps_per_s": steps / dt, "seconds": dt, "steps": steps, "cpu_s": cpu_s, "init_s": init_s,
           "compile_s": compile_s, "warmup_s": warm_s, "warmup_chunks": warm_chunks,
           "protagonist_updates": updates(state, "protagonist") - u0[0],
           "adversary_updates": updates(state, "adversary") - u0[1]}
    del state, chunk
    return out


def bench_torch(cfg, steps: int, threads: int) -> dict:
    from torch_reference import TorchTrainer

    t0 = time.perf_counter()
    tr = TorchTrainer(cfg, seed=cfg.seed, threads=threads)
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    tr.run(max(cfg.train.learning_starts - tr.env_steps, 1) + cfg.env.num_envs)
    warm_s = time.perf_counter() - t0
    res = tr.run(steps)
    res.update(steps_per_s=res["steps"] / res["seconds"], setup_s=setup_s, warmup_s=warm_s)
    return res


def _expected_updates(cfg, steps: int) -> int:
    return max(1, steps // cfg.train.train_every)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny version (< 1 min) to check the script")
    ap.add_argument("--cases", default="state:1,state:16,pixels:16",
                    help="comma-separated obs:N list (default: %(default)s)")
    ap.add_argument("--state-steps", type=int, default=2048,
                    help="timed env steps per state case (each implementation)")
    ap.add_argument("--pixel-steps", type=int, default=64,
                    help="timed env steps per pixel case (each implementation)")
    ap.add_argument("--threads", default="2,1",
                    help="torch.set_num_threads values to try; the best is reported (default %(default)s)")
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="extra config overrides for every case")
    args = ap.parse_args(argv)
    if args.quick:
        args.cases, args.state_steps, args.pixel_steps = "state:4", 256, 64

    if args.no_torch:  # JAX rows only: torch need not be installed (e.g. Python 3.12, no torch 2.13.0 file)
        torch_desc = "torch not used"
    else:
        import torch

        torch_desc = f"torch {torch.__version__} ({args.threads} threads)"
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}  {platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}, jax {jax.__version__}, {torch_desc}, load avg {_load()}")
    print(f"command: python {' '.join([sys.argv[0]] + (argv if argv is not None else sys.argv[1:]))}")
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent).stdout.strip()
        print(f"git {rev}; {rararl_jax._xla.describe()}")
    except OSError:
        pass
    rows = []
    for case in args.cases.split(","):
        obs, n = case.split(":")
        n = int(n)
        steps = args.pixel_steps if obs == "pixels" else args.state_steps
        chunk_steps = max(n, min(steps, 2048)) if obs == "state" else max(n, min(steps, 2 * n))
        cfg = make_config(obs, n, chunk_steps, args.quick, args.set)
        timed_chunks = max(1, math.ceil(steps / (cfg.chunk_iters * n)))
        print(f"\n== {obs} N={n}: scale {cfg.scale}, replay {cfg.train.replay_capacity}, "
              f"learning_starts {cfg.train.learning_starts}, chunk {cfg.chunk_iters * n} steps, "
              f"load avg {_load()}", flush=True)
        j = bench_jax(cfg, timed_chunks)
        print(f"  jax:   {j['steps_per_s']:9.1f} steps/s  ({j['steps']} steps in {j['seconds']:.1f}s, "
              f"{j['cpu_s']:.1f} CPU s: {j['steps'] / j['cpu_s']:.1f} per CPU second; "
              f"init {j['init_s']:.1f}s, compile {j['compile_s']:.1f}s, warm-up {j['warmup_s']:.1f}s; "
              f"updates P {j['protagonist_updates']} A {j['adversary_updates']} of "
              f"{_expected_updates(cfg, j['steps'])} each due)", flush=True)
        t = None
        for threads in ([] if args.no_torch else [int(x) for x in args.threads.split(",")]):
            r = bench_torch(cfg, j["steps"], threads)
            r["threads"] = threads
            share = " ".join(f"{k} {v / r['seconds']:.0%}" for k, v in r["times"].items())
            print(f"  torch ({threads} thr): {r['steps_per_s']:9.1f} steps/s  ({r['steps']} steps in "
                  f"{r['seconds']:.1f}s; setup {r['setup_s']:.1f}s, warm-up {r['warmup_s']:.1f}s; updates "
                  f"P {r['protagonist_updates']} A {r['adversary_updates']}; time: {share})", flush=True)
            if t is None or r["steps_per_s"] > t["steps_per_s"]:
                t = r
        rows.append((obs, n, j, t, _load()))
    print("\n| mode | obs | N | JAX steps/s | JAX steps per CPU s | PyTorch loop steps/s (threads) "
          "| ratio JAX/torch | JAX compile s | load avg |")
    print("|---|---|---|---|---|---|---|---|---|")
    for obs, n, j, t, load in rows:
        ts = f"{t['steps_per_s']:.1f} ({t['threads']})" if t else "-"
        ratio = f"{j['steps_per_s'] / t['steps_per_s']:.2f}" if t else "-"
        print(f"| {CONFIG} | {obs} | {n} | {j['steps_per_s']:.1f} | {j['steps'] / j['cpu_s']:.1f} | {ts} | "
              f"{ratio} | {j['compile_s']:.1f} | {load} |")
    print(f"\ndone {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, load avg {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

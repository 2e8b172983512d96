"""GPU check: pixel env steps/s, pixel DQN updates/s and paper-scale training steps/s, in one run.

Sized for 8 minutes of one H100 (not yet run on one: docs/performance.md).
Each section prints its compile time apart from its speed:

1. **pixel env**: ``AutoReset(make_env("michigan", obs_type="pixels"))``,
   first-person, uniformly random actions, N envs vmapped in one jitted
   ``lax.scan``; N = 256 and 1024; best of ``--repeats`` timed calls.
2. **pixel DQN update**: the paper's network (Nature torso, Dense 512,
   k = 10 heads), batch 32, 5 of the 10 heads per update with Poisson(1)
   counts, Adam; ``--scan`` updates per jitted call, each on its own batch.
3. **end-to-end**: ``bsdqnadvriskaverse`` at ``--scale paper`` (16 envs,
   replay 100k per agent, 400k frames), with ``schedule.xi=0`` so that the
   adversary acts from the start and both agents act and learn in the timed
   chunks (``benchmarks/train_speed.py``'s setting); init, compile and
   warm-up to ``learning_starts`` are timed apart, then ``--chunks`` chunks
   of ``--chunk-steps`` env steps.

    python benchmarks/gpu_check.py            # the check (one GPU, JAX with CUDA)
    python benchmarks/gpu_check.py --smoke    # tiny sizes on any machine (tests/test_gpu_check.py)

Output: the printed lines, and, under ``--out`` (default ``$OUT`` if set),
``gpu_check.txt`` (the same lines) and ``gpu_check.json`` (every number),
both rewritten after each section so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # train_speed, env_speed beside this file

import rararl_jax  # noqa: E402  (rararl_jax.jit: the project's XLA options, none off CPU)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from rararl_jax.agent import EnsembleQNetwork, Transition, bootstrap_mask, init_agent, make_optimizer, update  # noqa: E402

K, A, HEADS_PER_UPDATE = 10, 9, 5
#: (envs and steps per call, update batch and updates per call, chunk steps and timed chunks) per mode.
SIZES = {
    "gpu": {"envs": ((256, 200), (1024, 100)), "batch": 32, "scan": 50, "chunk_steps": 4000, "chunks": 3},
    "smoke": {"envs": ((2, 4), (4, 4)), "batch": 4, "scan": 2, "chunk_steps": 64, "chunks": 1},
}


class Report:
    """Printed lines and numbers, written under ``out`` (if any) after every section."""

    def __init__(self, out: str | None):
        self.out = Path(out) if out else None
        self.lines: list[str] = []
        self.numbers: dict = {}
        if self.out:
            self.out.mkdir(parents=True, exist_ok=True)

    def say(self, line: str) -> None:
        print(line, flush=True)
        self.lines.append(line)

    def save(self) -> None:
        if self.out:
            (self.out / "gpu_check.txt").write_text("\n".join(self.lines) + "\n")
            (self.out / "gpu_check.json").write_text(json.dumps(self.numbers, indent=1, default=float) + "\n")


def _best_time(fn, repeats: int) -> float:
    """Best wall seconds of ``repeats`` calls of ``fn()`` (which blocks)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def pixel_env(num_envs: int, num_steps: int, repeats: int) -> dict:
    """Compile seconds and best-of-``repeats`` env steps/s of N pixel envs (AutoReset, random actions)."""
    import env_speed

    return {"envs": num_envs, "steps_per_call": num_steps,
            **env_speed.jax_env_rate("pixels", num_envs, num_steps, repeats)}


def pixel_updates(batch: int, scan: int, repeats: int) -> dict:
    """Compile seconds and updates/s of the pixel ensemble-DQN update, ``scan`` per jitted call."""
    net = EnsembleQNetwork(K, A, torso="nature")
    opt = make_optimizer(1e-4)
    obs = jax.random.randint(jax.random.key(0), (scan, batch, 84, 84, 12), 0, 256).astype(jnp.uint8)
    data = Transition(obs=obs, action=jnp.broadcast_to(jnp.arange(batch, dtype=jnp.int32) % A, (scan, batch)),
                      ret=jnp.ones((scan, batch)), discount=jnp.full((scan, batch), 0.99),
                      next_obs=jnp.roll(obs, 1, axis=0), done=jnp.zeros((scan, batch), bool))
    agent = init_agent(jax.random.key(1), net, obs[0, :1], opt)

    def step(agent, data, key):
        def body(agent, xs):
            batch_t, k = xs
            return update(agent, batch_t, bootstrap_mask(k, batch, K, 1.0, HEADS_PER_UPDATE), net.apply, opt)[0], None
        return jax.lax.scan(body, agent, (data, jax.random.split(key, scan)))[0]

    t0 = time.perf_counter()
    step = rararl_jax.jit(step, donate_argnums=0).lower(agent, data, jax.random.key(2)).compile()
    compile_s = time.perf_counter() - t0
    box = {"agent": agent, "i": 2}

    def call():
        box["i"] += 1
        box["agent"] = step(box["agent"], data, jax.random.key(box["i"]))
        jax.block_until_ready(box["agent"])

    call()  # warm-up
    seconds = _best_time(call, repeats)
    return {"batch": batch, "heads": K, "updates_per_call": scan, "compile_s": compile_s,
            "updates_per_s": scan / seconds}


def end_to_end(smoke: bool, chunk_steps: int, chunks: int) -> dict:
    """``bsdqnadvriskaverse`` at ``paper`` scale (``smoke``: the smoke preset with pixels), xi = 0."""
    import train_speed

    cfg = train_speed.make_config("pixels", 16 if not smoke else 4, chunk_steps, smoke, [])
    out = train_speed.bench_jax(cfg, chunks)
    out.update(scale=cfg.scale, num_envs=cfg.env.num_envs, chunk_steps=cfg.chunk_iters * cfg.env.num_envs,
               replay_capacity=cfg.train.replay_capacity, frame_capacity=cfg.train.frame_capacity)
    return out


def _header() -> str:
    dev = jax.devices()[0]
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent).stdout.strip()
    except OSError:
        rev = "?"
    return (f"# gpu_check {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, git {rev or '?'}, {platform.machine()}, "
            f"{os.cpu_count()} CPUs, jax {jax.__version__}, backend {jax.default_backend()}, "
            f"{len(jax.devices())} x {getattr(dev, 'device_kind', dev.platform)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes, any backend (a test runs it)")
    ap.add_argument("--out", default=os.environ.get("OUT"), help="folder for gpu_check.txt/.json (default $OUT)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunks", type=int, default=None, help="timed end-to-end chunks")
    ap.add_argument("--chunk-steps", type=int, default=None, help="env steps per end-to-end chunk")
    ap.add_argument("--skip", default="", help="comma-separated sections to skip: env, update, train")
    args = ap.parse_args(argv)
    mode = "smoke" if args.smoke else "gpu"
    size = SIZES[mode]
    repeats = 1 if args.smoke else args.repeats
    skip = {s for s in args.skip.split(",") if s}
    rep = Report(args.out)
    start = time.perf_counter()
    rep.say(_header() + f", mode {mode}")
    if not args.smoke and jax.default_backend() != "gpu":
        rep.say(f"warning: backend {jax.default_backend()}, not gpu: these are not GPU numbers")
    rep.numbers.update(mode=mode, backend=jax.default_backend(), devices=[str(d) for d in jax.devices()])
    rep.save()
    if "env" not in skip:
        rep.numbers["pixel_env"] = []
        for n, steps in size["envs"]:
            r = pixel_env(n, steps, repeats)
            rep.numbers["pixel_env"].append(r)
            rep.say(f"pixel env, N={n}: {r['steps_per_s']:,.0f} env steps/s (compile {r['compile_s']:.1f} s; "
                    f"{steps} steps per call, best of {repeats}) [{time.perf_counter() - start:.0f} s]")
            rep.save()
    if "update" not in skip:
        r = pixel_updates(size["batch"], size["scan"], repeats)
        rep.numbers["pixel_update"] = r
        rep.say(f"pixel DQN update, batch {r['batch']}, k = {K}: {r['updates_per_s']:,.1f} updates/s "
                f"(compile {r['compile_s']:.1f} s; {r['updates_per_call']} per call, best of {repeats}) "
                f"[{time.perf_counter() - start:.0f} s]")
        rep.save()
    if "train" not in skip:
        r = end_to_end(args.smoke, args.chunk_steps or size["chunk_steps"], args.chunks or size["chunks"])
        rep.numbers["end_to_end"] = r
        rep.say(f"end-to-end bsdqnadvriskaverse, scale {r['scale']}, {r['num_envs']} envs, xi=0: "
                f"{r['steps_per_s']:,.1f} env steps/s ({r['steps']} steps in {r['seconds']:.1f} s; init "
                f"{r['init_s']:.1f} s, compile {r['compile_s']:.1f} s, warm-up {r['warmup_s']:.1f} s; updates "
                f"P {r['protagonist_updates']} A {r['adversary_updates']}) [{time.perf_counter() - start:.0f} s]")
        rep.save()
    rep.numbers["total_s"] = time.perf_counter() - start
    rep.say(f"# done in {rep.numbers['total_s']:.0f} s")
    rep.save()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Env steps/s of the JAX DrivingEnv against gymnasium's CarRacing-v3, measured in one run.

JAX: ``AutoReset(make_env("michigan", obs_type=...))``, N envs vmapped, one
jitted ``lax.scan`` over steps with uniformly random actions (auto-reset on);
first-person pixels and state observations, N = 1, 16, 256. Each setting is
timed ``--repeats`` times after a warm-up call; the best time is reported
(the machine may be shared). CarRacing-v3 (Box2D, 96x96 RGB): one env, and two
``AsyncVectorEnv`` workers, random continuous actions.

    python benchmarks/env_speed.py [--repeats 3] [--carracing-steps 1000]
    python benchmarks/env_speed.py --baseline 1e0cc13 [--rounds 3]   # this tree against a commit

``--baseline REV`` measures pixels and state at N = 256 for this tree and for
commit REV (checked out into a temporary git worktree), each in its own
process, alternating for ``--rounds`` rounds, and prints both and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import rararl_jax  # rararl_jax.jit: jax.jit with the project's XLA:CPU options
import jax
import numpy as np

from rararl_jax.env import AutoReset, make_env

# Steps per jitted call, per (obs_type, N): about a second of work each.
_STEPS = {("pixels", 1): 1000, ("pixels", 16): 400, ("pixels", 256): 60,
          ("state", 1): 4000, ("state", 16): 4000, ("state", 256): 1000}


def jax_env_rate(obs_type: str, num_envs: int, num_steps: int, repeats: int = 3,
                 track: str = "michigan", view: str = "first_person", auto_reset: bool = True) -> dict:
    """N vmapped envs (``AutoReset`` unless told) stepping with uniformly random actions in one jitted
    scan of ``num_steps``: ``{"compile_s", "steps_per_s"}`` (best of ``repeats`` calls after a warm-up)."""
    env = make_env(track, obs_type=obs_type, view=view)
    env = AutoReset(env) if auto_reset else env
    reset = rararl_jax.jit(jax.vmap(env.reset))

    def run(state, key):
        def body(state, k):
            a = jax.random.randint(k, (num_envs,), 0, env.action_size)
            state = jax.vmap(env.step)(state, a)
            return state, state.reward
        state, rewards = jax.lax.scan(body, state, jax.random.split(key, num_steps))
        return state, rewards.sum()

    state = reset(jax.random.split(jax.random.key(0), num_envs))
    t0 = time.perf_counter()
    run = rararl_jax.jit(run).lower(state, jax.random.key(1)).compile()
    compile_s = time.perf_counter() - t0
    state, r = run(state, jax.random.key(1))
    jax.block_until_ready(r)
    best = np.inf
    for i in range(repeats):
        t0 = time.perf_counter()
        state, r = run(state, jax.random.key(2 + i))
        jax.block_until_ready((state.obs, r))
        best = min(best, time.perf_counter() - t0)
    return {"compile_s": compile_s, "steps_per_s": num_envs * num_steps / best}


def jax_steps_per_second(obs_type: str, num_envs: int, num_steps: int, repeats: int = 3,
                         track: str = "michigan", view: str = "first_person", auto_reset: bool = True) -> float:
    """Best-of-``repeats`` env steps/s of N vmapped envs in one jitted scan (:func:`jax_env_rate`)."""
    return jax_env_rate(obs_type, num_envs, num_steps, repeats, track, view, auto_reset)["steps_per_s"]


def carracing_steps_per_second(num_steps: int = 300, workers: int = 0) -> float:
    """CarRacing-v3 steps/s: a single env (workers=0) or an AsyncVectorEnv."""
    import gymnasium as gym

    rng = np.random.default_rng(0)
    if workers == 0:
        env = gym.make("CarRacing-v3")
        env.reset(seed=0)
        env.step(env.action_space.sample())
        t0 = time.perf_counter()
        for _ in range(num_steps):
            _, _, term, trunc, _ = env.step(rng.uniform([-1, 0, 0], [1, 1, 1]).astype(np.float32))
            if term or trunc:
                env.reset()
        dt = time.perf_counter() - t0
        env.close()
        return num_steps / dt
    env = gym.vector.AsyncVectorEnv([lambda: gym.make("CarRacing-v3") for _ in range(workers)], context="spawn")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    t0 = time.perf_counter()
    for _ in range(num_steps):
        env.step(rng.uniform([-1, 0, 0], [1, 1, 1], size=(workers, 3)).astype(np.float32))
    dt = time.perf_counter() - t0
    env.close()
    return workers * num_steps / dt


_SIDE_BY_SIDE = (("pixels", 256), ("state", 256))


def _measure_in_process(tree: str, repeats: int) -> dict:
    """steps/s of _SIDE_BY_SIDE with the package of ``tree`` first on the path (a fresh process)."""
    env = {**os.environ, "PYTHONPATH": tree + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, __file__, "--measure-json", "--repeats", str(repeats)],
                         env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def side_by_side(rev: str, rounds: int, repeats: int) -> None:
    """This tree against commit ``rev``: alternating processes, best of each."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory() as tmp:
        old = os.path.join(tmp, "baseline")
        subprocess.run(["git", "-C", here, "worktree", "add", "--detach", old, rev], check=True,
                       capture_output=True)
        try:
            best = {"this tree": {}, rev: {}}
            for r in range(rounds):
                for name, tree in (("this tree", here), (rev, old)):
                    for k, v in _measure_in_process(tree, repeats).items():
                        best[name][k] = max(best[name].get(k, 0.0), v)
                    print(f"  round {r + 1}: {name}: " + ", ".join(f"{k} {v:,.0f}" for k, v in best[name].items()),
                          flush=True)
        finally:
            subprocess.run(["git", "-C", here, "worktree", "remove", "--force", old], check=False)
    print(f"\n| env, N = 256 | this tree | {rev} | ratio |\n|---|---:|---:|---:|")
    for obs_type, n in _SIDE_BY_SIDE:
        k = f"{obs_type}:{n}"
        print(f"| {obs_type} | {best['this tree'][k]:,.0f} | {best[rev][k]:,.0f} | "
              f"{best['this tree'][k] / best[rev][k]:.2f}x |")


def main(argv=None) -> None:
    """Parse arguments, run all measurements and print a Markdown table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--carracing-steps", type=int, default=1000,
                    help="CarRacing steps per measurement (300 gave 263-340 steps/s across runs)")
    ap.add_argument("--skip-carracing", action="store_true")
    ap.add_argument("--baseline", metavar="REV", help="compare with commit REV (pixels and state, N = 256)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds with --baseline")
    ap.add_argument("--measure-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.measure_json:
        print(json.dumps({f"{o}:{n}": jax_steps_per_second(o, n, _STEPS[(o, n)], args.repeats)
                          for o, n in _SIDE_BY_SIDE}))
        return
    if args.baseline:
        print(f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}  {platform.processor() or platform.machine()}, "
              f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.1f}, jax {jax.__version__}", flush=True)
        side_by_side(args.baseline, args.rounds, args.repeats)
        return
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}  {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.1f}, jax {jax.__version__}, "
          f"{rararl_jax._xla.describe()}", flush=True)
    rows = []
    for obs_type in ("pixels", "state"):
        for n in (1, 16, 256):
            sps = jax_steps_per_second(obs_type, n, _STEPS[(obs_type, n)], args.repeats)
            rows.append((f"DrivingEnv {obs_type}" + (" first-person" if obs_type == "pixels" else ""), n, sps))
            print(f"  measured {rows[-1][0]} N={n}: {sps:,.0f} steps/s", flush=True)
    ref = None
    if not args.skip_carracing:
        single = carracing_steps_per_second(args.carracing_steps, 0)
        rows.append(("gymnasium CarRacing-v3 single", 1, single))
        print(f"  measured CarRacing single: {single:,.0f} steps/s", flush=True)
        ref = carracing_steps_per_second(args.carracing_steps, 2)
        rows.append(("gymnasium CarRacing-v3 AsyncVectorEnv, 2 workers", 2, ref))
    print("\n| env | N | steps/s | vs CarRacing (2 workers) |\n|---|---:|---:|---:|")
    for name, n, sps in rows:
        ratio = f"{sps / ref:,.1f}x" if ref else "-"
        print(f"| {name} | {n} | {sps:,.0f} | {ratio} |")


if __name__ == "__main__":
    main()

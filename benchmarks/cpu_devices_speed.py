"""Training steps/s with the seeds on one CPU device against sharded over several (``--cpu-devices``).

Each device count runs in its own process (JAX's CPU device count is fixed when its backend starts):
``--config`` at ``--scale`` with ``--seeds`` seeds vmapped, ``train.learning_starts=1000`` so that
every chunk updates, chunks of ``--chunk-steps`` env steps per seed, the best of ``--repeats``
chunks after a warm-up chunk. Steps/s are env steps summed over envs and seeds.

    python benchmarks/cpu_devices_speed.py                   # bsdqn, paper_state, 6 seeds, 1 and 2 devices
    python benchmarks/cpu_devices_speed.py --config bsdqnadvriskaverse --set schedule.xi=0  # both agents learn
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # _machine beside this file

from _machine import footer, header  # noqa: E402

_CHILD = """
import json, sys, time
from rararl_jax import sweep
ndev, seeds, config, scale, steps, repeats = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4], int(sys.argv[5]), int(sys.argv[6])
extra = sys.argv[7:]
sweep.use_cpu_devices(ndev)
import jax
from rararl_jax import train
from rararl_jax.config import load_config
cfg = load_config(config, scale, [f"train.chunk_steps={steps}", "train.learning_starts=1000", *extra])
fns = train.make_train(cfg)
init_v, chunk_v = sweep.vmap_seeds(fns.init, fns.train_chunk)
sh = sweep.seed_sharding(seeds)
st = sweep.shard(init_v(sweep.shard(sweep.seed_keys(0, seeds), sh)), sh)
t0 = time.perf_counter(); st, _ = chunk_v(st); jax.block_until_ready(st); first = time.perf_counter() - t0
times = []
for _ in range(repeats):
    t0 = time.perf_counter(); st, _ = chunk_v(st); jax.block_until_ready(st); times.append(time.perf_counter() - t0)
print(json.dumps({"devices": len(jax.devices()), "sharded": sh is not None, "first_s": first,
                  "best_s": min(times), "steps_per_s": seeds * steps / min(times)}))
"""


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="bsdqn")
    p.add_argument("--scale", default="paper_state")
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    p.add_argument("--chunk-steps", type=int, default=16_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="extra config overrides (e.g. schedule.xi=0: a learned adversary learns from the start)")
    args = p.parse_args()
    header()
    rows = []
    for n in args.devices:
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", _CHILD, str(n), str(args.seeds), args.config, args.scale,
                              str(args.chunk_steps), str(args.repeats), *args.overrides], capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"  {n} device(s): {rows[-1]['steps_per_s']:,.0f} env steps/s ({time.perf_counter() - t0:.0f} s)", flush=True)
    base = rows[0]["steps_per_s"]
    extra = f" with {', '.join(args.overrides)}" if args.overrides else ""
    print(f"\n`{args.config}` at `{args.scale}`{extra}, {args.seeds} seeds, chunks of {args.chunk_steps:,} env steps per seed, "
          f"best of {args.repeats}\n")
    print("| CPU devices | seeds sharded | env steps/s summed | against the first row |")
    print("|---:|---|---:|---:|")
    for r in rows:
        print(f"| {r['devices']} | {'yes' if r['sharded'] else 'no'} | {r['steps_per_s']:,.0f} | "
              f"{r['steps_per_s'] / base:.2f}x |")
    footer()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

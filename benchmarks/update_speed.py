"""Update speed of the ensemble-DQN step: JAX (this package) vs PyTorch CPU.

Prints jitted updates/s at batch 32 for the pixel network (Nature torso,
k = 10) and the state network (MLP torso, k = 10), for one agent and for two
agents updated one after the other inside one jit (how the trainer updates
protagonist and adversary), and, in the same run, the same update written in
PyTorch (eager, channels_last, and torch.compile if it compiles quickly).
Each number is the best of ``--reps`` timed blocks of ``--iters`` updates.

    python benchmarks/update_speed.py [--iters 20] [--reps 3] [--no-torch] [--no-compile]
                                      [--torch-threads 2,1]

A pixel update is ~3.45 GFLOP (forward on s and s', backward on s).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import rararl_jax  # rararl_jax.jit: jax.jit with the project's XLA:CPU options
import jax
import jax.numpy as jnp

from rararl_jax.agent import (
    EnsembleQNetwork, Transition, bootstrap_mask, init_agent, make_optimizer, update,
)

B, K, A, STATE_DIM = 32, 10, 9, 16


def _time(fn, iters: int, reps: int) -> float:
    """Best updates/s over ``reps`` blocks of ``iters`` calls of ``fn()``."""
    fn(), fn()
    best = 0.0
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        best = max(best, iters / (time.perf_counter() - t0))
    return best


def _jax_case(pixels: bool, two_agents: bool, iters: int, reps: int, conv_impl: str | None = None,
              scan_steps: int = 0) -> float:
    """Updates/s of one (or two, one after the other) agents' jitted update.

    ``scan_steps = 0``: one update per jitted call, called from a Python loop.
    ``scan_steps > 0``: that many updates per jitted call inside one
    ``lax.scan``, as the trainer runs them; every scan step gets its own batch
    (a scanned-over stack of different batches), so nothing is loop-invariant
    for XLA to hoist, and the scan allocates its working buffers once per call
    rather than once per update.
    """
    lead = (scan_steps,) if scan_steps else ()
    if pixels:
        net = EnsembleQNetwork(K, A, torso="nature", conv_impl=conv_impl)
        obs = jax.random.randint(jax.random.key(0), (*lead, B, 84, 84, 12), 0, 256).astype(jnp.uint8)
    else:
        net = EnsembleQNetwork(K, A, torso="mlp")
        obs = jax.random.normal(jax.random.key(0), (*lead, B, STATE_DIM))
    opt = make_optimizer(1e-4)
    sample = obs[(0,) * len(lead)][:1]
    agents = [init_agent(jax.random.key(i + 1), net, sample, opt) for i in range(2 if two_agents else 1)]
    # The batch is an argument, not a closed-over constant: as a constant XLA would
    # fold the input preprocessing (uint8 -> float, space-to-depth) into the program
    # at compile time, which a trainer sampling from replay never gets.
    next_obs = jnp.roll(obs, 1, axis=0) if scan_steps else obs[::-1]
    data = Transition(obs=obs, action=jnp.broadcast_to(jnp.arange(B, dtype=jnp.int32) % A, (*lead, B)),
                      ret=jnp.ones((*lead, B)), discount=jnp.full((*lead, B), 0.99), next_obs=next_obs,
                      done=jnp.zeros((*lead, B), bool))

    def update_all(agents, batch, key):
        return [update(ag, batch, bootstrap_mask(k, B, K, 1.0, 5), net.apply, opt)[0]
                for ag, k in zip(agents, jax.random.split(key, len(agents)))]

    def step(agents, data, key):
        if not scan_steps:
            return update_all(agents, data, key)
        body = lambda agents, xs: (update_all(agents, *xs), None)  # noqa: E731
        return jax.lax.scan(body, agents, (data, jax.random.split(key, scan_steps)))[0]

    step = rararl_jax.jit(step, donate_argnums=0)
    state = {"agents": agents, "key": jax.random.key(9)}

    def run():
        state["key"], k = jax.random.split(state["key"])
        state["agents"] = step(state["agents"], data, k)
        jax.block_until_ready(state["agents"])

    if not scan_steps:
        return _time(run, iters, reps)
    return scan_steps * _time(run, max(1, iters // scan_steps), reps)


def _torch_cases(iters: int, reps: int, compile_: bool, threads: int) -> dict[str, float]:
    import torch
    import torch.nn as tnn

    torch.manual_seed(0)
    torch.set_num_threads(threads)

    class Net(tnn.Module):
        def __init__(self, pixels: bool):
            super().__init__()
            if pixels:
                self.torso = tnn.Sequential(
                    tnn.Conv2d(12, 32, 8, 4), tnn.ReLU(), tnn.Conv2d(32, 64, 4, 2), tnn.ReLU(),
                    tnn.Conv2d(64, 64, 3, 1), tnn.ReLU(), tnn.Flatten(), tnn.Linear(3136, 512), tnn.ReLU())
            else:
                self.torso = tnn.Sequential(tnn.Linear(STATE_DIM, 256), tnn.ReLU(), tnn.Linear(256, 256),
                                            tnn.ReLU(), tnn.Linear(256, 512), tnn.ReLU())
            self.heads = tnn.Linear(512, K * A)
            self.pixels = pixels

        def forward(self, x):
            if self.pixels:
                x = x.float() / 255.0
            return self.heads(self.torso(x)).view(-1, K, A)

    def make(pixels: bool):
        net, tgt = Net(pixels), Net(pixels)
        tgt.load_state_dict(net.state_dict())
        if pixels:
            net, tgt = net.to(memory_format=torch.channels_last), tgt.to(memory_format=torch.channels_last)
            obs = torch.randint(0, 256, (B, 12, 84, 84), dtype=torch.uint8).contiguous(memory_format=torch.channels_last)
        else:
            obs = torch.randn(B, STATE_DIM)
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        act = torch.arange(B) % A
        ret, disc = torch.ones(B), torch.full((B,), 0.99)
        nxt = obs.flip(0)

        def step():
            counts = torch.poisson(torch.ones(B, K))
            keep = torch.zeros(K)
            keep[torch.randperm(K)[:5]] = 1.0
            mask = counts * keep
            with torch.no_grad():
                y = ret[:, None] + disc[:, None] * tgt(nxt).max(-1).values
            q = net(obs).gather(2, act[:, None, None].expand(B, K, 1))[..., 0]
            per = tnn.functional.huber_loss(q, y, reduction="none", delta=1.0)
            loss = (mask * per).sum() / mask.sum().clamp(min=1.0)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return step

    out = {}
    for pixels in (True, False):
        name = "pixels" if pixels else "state"
        out[f"torch eager {name} t{threads}"] = _time(make(pixels), iters, reps)
        if compile_:
            try:
                step = torch.compile(make(pixels))
                t0 = time.perf_counter()
                step()
                if time.perf_counter() - t0 < 180:
                    out[f"torch.compile {name} t{threads}"] = _time(step, iters, reps)
            except Exception as e:  # noqa: BLE001  (report and go on)
                print(f"torch.compile {name} failed: {type(e).__name__}: {e}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--no-torch", action="store_true")
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--torch-threads", default="2,1",
                    help="comma list; torch's OpenMP pool collapses on a loaded 2-core box, so 1 is tried too")
    args = ap.parse_args()
    print(f"{time.strftime('%Y-%m-%d %H:%M:%S')}  {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.1f}, jax {jax.__version__}, "
          f"{rararl_jax._xla.describe()}")
    rows = []
    # Pixels: "lax" = XLA convolutions (fastest as a standalone jitted call), "dot" = the
    # convolutions written as matmuls, the CPU default because it stays fast inside the
    # trainer's lax.scan (see docs/perf_conv_loop.md).
    cases = [(True, two, impl) for impl in ("lax", "dot") for two in (False, True)]
    cases += [(False, two, None) for two in (False, True)]
    for pixels, two, impl in cases:
            ups = _jax_case(pixels, two, args.iters, args.reps, impl)
            name = (f"jax {'pixels' if pixels else 'state'} {'2 agents' if two else '1 agent'}"
                    + (f" {impl}" if impl else ""))
            rows.append((name, ups))
            extra = f"  (each call updates both agents: {2 * ups:.1f} agent-updates/s)" if two else ""
            print(f"{name:32s} {ups:8.1f} updates/s{extra}", flush=True)
    for pixels, two in ((True, False), (True, True), (False, False), (False, True)):
        ups = _jax_case(pixels, two, args.iters, args.reps, scan_steps=8)
        name = f"jax {'pixels' if pixels else 'state'} {'2 agents' if two else '1 agent'} scan"
        rows.append((name, ups))
        extra = f"  (each step updates both agents: {2 * ups:.1f} agent-updates/s)" if two else ""
        print(f"{name:32s} {ups:8.1f} updates/s{extra}", flush=True)
    print(f"load avg now {os.getloadavg()[0]:.1f}")
    if not args.no_torch:
        import torch
        print(f"torch {torch.__version__}")
        for threads in (int(t) for t in args.torch_threads.split(",")):
            for name, ups in _torch_cases(args.iters, args.reps, not args.no_compile, threads).items():
                rows.append((name, ups))
                print(f"{name:32s} {ups:8.1f} updates/s", flush=True)
    print(f"load avg now {os.getloadavg()[0]:.1f}")
    best = dict(rows)
    for kind in ("pixels", "state"):
        tb = max([v for k, v in best.items() if k.startswith("torch") and kind in k], default=None)
        if tb:
            jb = max(v for k, v in best.items() if k.startswith(f"jax {kind} 1 agent"))
            print(f"ratio jax-best/torch-best {kind} (1 agent): {jb / tb:.2f}")


if __name__ == "__main__":
    main()

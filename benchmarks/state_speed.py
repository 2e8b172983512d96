"""Training speed on the state path, step by step, and the projected wall time of a reproduction.

Two parts, each measured in this one run (best and median of ``--repeats`` timed blocks, run
round-robin so that a change of load hits every row alike):

1. **Phases** of one training iteration of ``--config`` (default ``bsdqnadvriskaverse``) at
   ``--scale`` (default ``paper_state``) with ``--seeds`` seeds vmapped, each a jitted
   ``lax.scan`` of ``--iters`` iterations over the trainer's own functions (``rararl_jax.train``):

   * ``env``: the env step alone (random actions, auto-reset);
   * ``turn``: who acts, acting (both agents' networks) and the env step (``rollout.turn``);
   * ``turn + store``: and the replay write (frame ring and the agents' span rings);
   * ``learn``: the updates of every learning agent (sampling, bootstrap masks, TD loss, Adam,
     target sync) on a filled replay, every learner due, one agent after the other;
   * ``learn, both agents in one vmapped update``: an alternative the trainer does not use (one set
     of matrix products for both agents, stacked on an agent axis; slower on a 2-core CPU);
   * ``iteration``: all of it, what ``train_chunk`` runs.

2. **Projection** (``--project``): the real ``train_chunk`` of each of the six configs at the scale,
   seeds vmapped, in each phase of schedule Xi that runs at its own speed (before xi only the
   protagonist learns; after xi a learned adversary learns too), then
   ``sum over configs of seeds * (xi / rate_before + (total - xi) / rate_after)``: the projected
   training wall time of ``reproduce`` (compile time, evaluation and checkpoints not included; the
   compile time is printed).

Steps/s are env steps summed over envs and seeds.

    python benchmarks/state_speed.py                         # phases, ~3 min on 2 cores
    python benchmarks/state_speed.py --project               # and the projection, ~10 min
    python benchmarks/state_speed.py --quick                 # smoke version (< 1 min)
    python benchmarks/state_speed.py --project-only --seeds 6 --cpu-devices 2   # seeds sharded over 2 devices
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # _machine beside this file

import rararl_jax  # noqa: E402,F401  (rararl_jax.jit: the project's XLA:CPU options)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _machine import footer, header, load_avg  # noqa: E402

from rararl_jax import sweep, train  # noqa: E402
from rararl_jax._xla import jit  # noqa: E402
from rararl_jax.agent import dqn  # noqa: E402
from rararl_jax.config import CONFIG_NAMES, load_config  # noqa: E402
from rararl_jax.env import NUM_ACTIONS  # noqa: E402


def _warm_state(config, seeds: int, s):
    """A seed-vmapped state after enough real iterations that every learner can sample."""
    fns = train.make_train(config, max_traces=10)
    init_v, chunk_v = sweep.vmap_seeds(fns.init, fns.train_chunk)
    state = init_v(sweep.seed_keys(config.seed, seeds))
    while int(np.min(np.asarray(state.counters.env_steps))) < config.train.learning_starts:
        state, _ = chunk_v(state)
    for spec in s.learners:
        assert bool(np.all(np.asarray(jax.vmap(lambda r: train._can_sample(s, spec, r))(state.replay)))), spec.name
    return jax.block_until_ready(state)


def _phase_bodies(s) -> dict:
    """``{label: body(state) -> state}``: one iteration of each phase (the trainer's own functions)."""
    n = s.config.env.num_envs

    def env_only(st):
        keys = train._split(st.rng)
        actions = jax.random.randint(keys.act[0], (n,), 0, NUM_ACTIONS)
        return st.replace(env_state=jax.vmap(s.env.step)(st.env_state, actions), rng=keys.rng)

    def turn(st):
        keys = train._split(st.rng)
        return st.replace(env_state=train._turn(s, st, keys).state, rng=keys.rng)

    def turn_store(st):
        keys = train._split(st.rng)
        t = train._turn(s, st, keys)
        return st.replace(env_state=t.state, replay=train._store(s, st.replay, st.env_state, t), rng=keys.rng)

    def learn(st):  # the counters stay put, so every iteration is due
        keys = train._split(st.rng)
        agents, _ = train._learn(s, st, st.replay, keys)
        return st.replace(agents=agents, rng=keys.rng)

    bodies = {"env": env_only, "turn": turn, "turn + store": turn_store, "learn": learn}
    if len(s.learners) == 2 and s.learners[0].network == s.learners[1].network:
        bodies["learn, both agents in one vmapped update"] = lambda st: _learn_vmapped(s, st)
    bodies["iteration"] = lambda st: train._iteration(s, st, None)[0]
    return bodies


def _learn_vmapped(s, st):
    """The alternative the trainer does not use (slower on this CPU): both agents' updates vmapped over a
    stacked agent axis, one set of matrix products for both (no target sync; otherwise like ``learn``)."""
    keys = train._split(st.rng)
    p, a = s.learners
    stack = lambda *xs: jnp.stack(xs)  # noqa: E731
    agent = jax.tree.map(stack, st.agents[p.name], st.agents[a.name])
    rates = (st.hparams[p.name].mask_rate, st.hparams[a.name].mask_rate)

    def one(agent, key):
        k = jax.random.split(key, 4)
        batch = jax.tree.map(stack, train._sample(s, p, st.replay, k[0]), train._sample(s, a, st.replay, k[1]))
        (hp, mp), (ha, ma) = train._mask(s, p, k[2], rates[0]), train._mask(s, a, k[3], rates[1])
        agent, _ = jax.vmap(lambda g, b, m, h: dqn.update(g, b, m, p.network.apply, p.optimizer, h))(
            agent, batch, stack(mp, ma), stack(hp, ha))
        return agent, None

    agent, _ = jax.lax.scan(one, agent, jax.random.split(keys.learn[0], s.updates_per_iter))
    agents = {x.name: jax.tree.map(lambda v, i=i: v[i], agent) for i, x in enumerate((p, a))}
    return st.replace(agents=agents, rng=keys.rng)


def _round_robin(programs: dict, repeats: int) -> dict:
    """``{label: [seconds per call]}``: every program called once per round, ``repeats`` rounds."""
    times = {k: [] for k in programs}
    for _ in range(repeats):
        for label, (fn, arg) in programs.items():
            t0 = time.perf_counter()
            programs[label] = (fn, jax.block_until_ready(fn(arg)))
            times[label].append(time.perf_counter() - t0)
    return times


def phases(config, seeds: int, iters: int, repeats: int) -> None:
    s = train._setup(config, None)
    state = _warm_state(config, seeds, s)
    per_iter = config.env.num_envs * seeds
    programs, compile_s = {}, {}
    for label, body in _phase_bodies(s).items():
        scan = lambda st, body=body: jax.lax.scan(lambda c, _: (body(c), None), st, None, length=iters)[0]  # noqa: E731
        t0 = time.perf_counter()
        fn = jit(jax.vmap(scan)).lower(state).compile()
        compile_s[label] = time.perf_counter() - t0
        programs[label] = (fn, fn(state))  # one untimed call each
    times = _round_robin(programs, repeats)
    print(f"\n== phases: {config.name} @ {config.scale}, {seeds} seeds x {config.env.num_envs} envs, "
          f"{iters} iterations per block, best / median of {repeats}; load avg {load_avg()}")
    print(f"   learners: {', '.join(a.name for a in s.learners)}; {s.updates_per_iter} update(s) per learner "
          f"per iteration; network {config.protagonist.mlp_features} + Dense {config.protagonist.hidden}, "
          f"k = {config.protagonist.num_heads}")
    print("| phase | ms per iteration (best) | env steps/s summed (best) | (median) | compile s |")
    print("|---|---:|---:|---:|---:|")
    for label, ts in times.items():
        best, med = min(ts) / iters, float(np.median(ts)) / iters
        print(f"| {label} | {1e3 * best:.3f} | {per_iter / best:,.0f} | {per_iter / med:,.0f} | "
              f"{compile_s[label]:.1f} |", flush=True)


# Configs whose compiled training programs differ; the others run at the speed of their twin here
# (bsdqnadv and bsdqnrandriskaverse differ from their twins only by lambda, a traced value).
_TWINS = {"bsdqnrandriskaverse": "bsdqnrand", "bsdqnadv": "bsdqnadvriskaverse"}


def project(scale: str, seeds: int, steps: int, repeats: int, extra: list[str]) -> None:
    """Measure train_chunk per config and phase; print the projected training wall time of reproduce."""
    programs, meta = {}, {}
    for name in CONFIG_NAMES:
        if name in _TWINS:
            continue
        base = load_config(name, scale, extra)
        kinds = [("after xi", 0)]  # xi = 0: from the first step, every learner of the config learns
        if base.learns_adversary:  # before xi only the protagonist learns
            kinds.insert(0, ("before xi", base.train.total_steps))
        for phase, xi in kinds:
            over = list(extra) + [f"schedule.xi={xi}", f"train.chunk_steps={steps}",
                                  f"train.learning_starts={min(base.train.learning_starts, steps)}"]
            if xi:
                over.append(f"train.total_steps={xi}")
            cfg = load_config(name, scale, over)
            fns = train.make_train(cfg)
            init_v, chunk_v = sweep.vmap_seeds(fns.init, fns.train_chunk)
            sharding = sweep.seed_sharding(seeds)  # over --cpu-devices, as the trainer shards (None on one)
            state = sweep.shard(init_v(sweep.shard(sweep.seed_keys(cfg.seed, seeds), sharding)), sharding)
            t0 = time.perf_counter()
            fn = chunk_v.lower(state).compile()
            c_s = time.perf_counter() - t0
            for _ in range(2 if xi == 0 else 1):  # past learning_starts, and the adversary's first batch
                state, _ = fn(state)
            programs[(name, phase)] = (lambda st, fn=fn: fn(st)[0], jax.block_until_ready(state))
            meta[(name, phase)] = (cfg.chunk_iters * cfg.env.num_envs * seeds, c_s, fns.agents)
    times = _round_robin(programs, repeats)
    print(f"\n== projection: train_chunk of each config at scale {scale}, {seeds} seeds vmapped"
          f"{f', sharded over {len(jax.devices())} devices' if sweep.seed_sharding(seeds) else ''}, blocks of "
          f"{steps} env steps per seed, best / median of {repeats}; load avg {load_avg()}")
    print("| config | phase | learning | env steps/s summed (best) | (median) | compile s |")
    print("|---|---|---|---:|---:|---:|")
    rate = {}
    for (name, phase), ts in times.items():
        n_steps, c_s, agents = meta[(name, phase)]
        rate[(name, phase)] = (n_steps / min(ts), n_steps / float(np.median(ts)))
        learning = " + ".join(a.name for a in agents.learners) if phase == "after xi" else "protagonist"
        print(f"| {name} | {phase} | {learning} | {rate[(name, phase)][0]:,.0f} | {rate[(name, phase)][1]:,.0f} "
              f"| {c_s:.1f} |", flush=True)
    total = {"best": 0.0, "median": 0.0}
    print("\n| config | seeds | env steps | projected training s (best rates) | (median rates) |")
    print("|---|---:|---:|---:|---:|")
    for name in CONFIG_NAMES:
        cfg = load_config(name, scale, extra)
        twin = _TWINS.get(name, name)
        before = rate.get((twin, "before xi"), rate[(twin, "after xi")])
        after = rate[(twin, "after xi")]
        xi = min(cfg.schedule.xi, cfg.train.total_steps) if cfg.perturbs else 0
        row = [seeds * (xi / before[i] + (cfg.train.total_steps - xi) / after[i]) for i in (0, 1)]
        total["best"] += row[0]
        total["median"] += row[1]
        print(f"| {name} | {seeds} | {cfg.train.total_steps * seeds:,} | {row[0]:,.0f} | {row[1]:,.0f} |")
    steps_all = sum(load_config(n, scale, extra).train.total_steps for n in CONFIG_NAMES) * seeds
    print(f"| all six | {seeds} | {steps_all:,} | **{total['best']:,.0f} s = {total['best'] / 3600:.2f} h** | "
          f"{total['median']:,.0f} s = {total['median'] / 3600:.2f} h |")
    print(f"mean rate over the reproduction: {steps_all / total['best']:,.0f} env steps/s summed (best), "
          f"{steps_all / total['median']:,.0f} (median)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="bsdqnadvriskaverse")
    ap.add_argument("--scale", default="paper_state")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--iters", type=int, default=400, help="iterations per timed block of a phase")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--project", action="store_true", help="also measure every config and project reproduce")
    ap.add_argument("--project-steps", type=int, default=16_000, help="env steps per seed per timed block")
    ap.add_argument("--quick", action="store_true", help="smoke scale, tiny blocks (checks the script)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="extra config overrides")
    ap.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                    help="split the CPU into N devices; the projection shards the seeds over them as the trainer does")
    ap.add_argument("--project-only", action="store_true", help="skip the phases, measure the projection only")
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    if args.quick:
        args.scale, args.seeds, args.iters, args.repeats, args.project_steps = "smoke", 2, 8, 2, 160
    if args.cpu_devices is not None:
        sweep.use_cpu_devices(args.cpu_devices)  # before the header asks JAX anything
    header(argv)
    over = list(args.set) + ["schedule.xi=0"]  # phases: every learner acts and learns
    if not args.quick:
        over += ["train.learning_starts=2000", "train.chunk_steps=2048"]
    if not args.project_only:
        phases(load_config(args.config, args.scale, over), args.seeds, args.iters, args.repeats)
    if args.project or args.project_only:
        project(args.scale, args.seeds, args.project_steps, args.repeats, list(args.set))
    footer()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

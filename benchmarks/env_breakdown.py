"""Where a pixel env step's time goes (run by hand): AutoReset step, plain step, rendering alone.

N = 256 envs, 16 steps per jitted lax.scan, random actions, michigan, first-person pixels.

    python benchmarks/env_breakdown.py
"""
import time
import rararl_jax, jax, jax.numpy as jnp
from rararl_jax.env import make_env, AutoReset
N, T = 256, 16
env = make_env("michigan", obs_type="pixels")
def run(stepper):
    def f(state, key):
        def body(st, k):
            a = jax.random.randint(k, (N,), 0, 9)
            st = jax.vmap(stepper)(st, a)
            return st, st.reward.sum()
        return jax.lax.scan(body, state, jax.random.split(key, T))
    return jax.jit(f)
st0 = jax.vmap(AutoReset(env).reset)(jax.random.split(jax.random.key(0), N))
for name, stepper in (("autoreset", AutoReset(env).step), ("plain", env.step)):
    f = run(stepper)
    s, _ = f(st0, jax.random.key(1)); jax.block_until_ready(s)
    t = time.perf_counter()
    for i in range(3):
        s, r = f(s, jax.random.key(i)); 
    jax.block_until_ready(r)
    dt = (time.perf_counter() - t) / 3
    print(f"{name}: {N * T / dt:,.0f} steps/s", flush=True)
# render only in the same scan structure
r = env.renderer
def fr(xy, h, key):
    def body(c, k):
        img = jax.vmap(r.first_person)(xy + c, h)
        return c + 0.1, img[:, 0, 0, 0].sum()
    return jax.lax.scan(body, jnp.zeros(2), jax.random.split(key, T))[1]
g = jax.jit(fr)
xy, h = st0.pipeline_state.car.xy, st0.pipeline_state.car.heading
jax.block_until_ready(g(xy, h, jax.random.key(0)))
t = time.perf_counter(); [jax.block_until_ready(g(xy, h, jax.random.key(i))) for i in range(3)]
print(f"render-only scan: {N * T / ((time.perf_counter() - t) / 3):,.0f} frames/s")

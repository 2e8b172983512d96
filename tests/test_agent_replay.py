"""Tests for rararl_jax.agent.replay on hand-built trajectories.

Frames carry their identity: frame value = 1000 * env + global_step + 1, so
every sampled stack tells which slots it read.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax.agent import make_replay
from rararl_jax.schedule import ADVERSARY, Turns, actor_at

TRANSFORMS = [pytest.param(lambda f: f, id="eager"), pytest.param(jax.jit, id="jit")]


def _fill(rb, steps):
    """steps: list over time of dicts of [N] arrays. Returns state."""
    st = rb.init()
    add = jax.jit(rb.add)
    for s in steps:
        st = add(st, s["frame"], s["action"], s["reward"], s["terminated"], s["truncated"], s["actor"], s["first"])
    return st


def _step(n, g, actor, reward, term=False, trunc=False, first=False):
    ids = 1000 * np.arange(n) + g + 1
    return dict(frame=jnp.asarray(ids[:, None], jnp.int32), action=jnp.full(n, g, jnp.int32),
                reward=jnp.full(n, reward, jnp.float32), terminated=jnp.full(n, term),
                truncated=jnp.full(n, trunc), actor=jnp.full(n, actor, jnp.int32),
                first=jnp.full(n, first))


def _hand_trajectory():
    # slot: actor, reward, term, trunc, first   (P=0, A=1, -1 = auto-reset slot)
    rows = [(0, 1, 0, 0, 1), (0, 2, 0, 0, 0), (1, 4, 0, 0, 0), (0, 8, 0, 0, 0), (0, 16, 1, 0, 0),
            (-1, 0, 0, 0, 0), (0, 1, 0, 0, 1), (1, 2, 0, 0, 0), (0, 4, 0, 1, 0), (-1, 0, 0, 0, 0),
            (0, 1, 0, 0, 1)] + [(0, 0, 0, 0, 0)] * 6
    return [_step(1, g, a, r, bool(te), bool(tr), bool(f)) for g, (a, r, te, tr, f) in enumerate(rows)]


def _collect(rb, st, agent, tf, draws=4, seed=0):
    """Sample repeatedly; map action (= global step) -> one transition (as numpy)."""
    sample = tf(rb.sample)
    out = {}
    for i in range(draws):
        tr = jax.tree.map(np.asarray, sample(st, jax.random.key(seed + i), agent))
        for b in range(tr.action.shape[0]):
            item = jax.tree.map(lambda x: x[b], tr)
            g = int(item.action)
            if g in out:  # same slot -> identical transition
                np.testing.assert_array_equal(out[g].obs, item.obs)
                assert out[g].ret == item.ret
            out[g] = item
    return out


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_hand_built_returns_discounts_and_stacks(tf):
    rb = make_replay(1, 32, (1,), jnp.int32, stack=3, horizon=4, gamma=0.5, batch_size=128)
    st = _fill(rb, _hand_trajectory())
    P = _collect(rb, st, 0, tf)
    A = _collect(rb, st, 1, tf)
    # each agent gets only its own steps; newest `horizon` slots (13..16) not sampleable
    assert sorted(A) == [2, 7]
    assert sorted(P) == [0, 1, 3, 4, 6, 8, 10, 11, 12]
    f = lambda *gs: np.array(gs) + 1  # frame ids of global steps
    # protagonist just before the adversary's turn: spans the adversary step
    assert P[1].ret == pytest.approx(2 + 0.5 * 4) and P[1].discount == pytest.approx(0.25)
    np.testing.assert_array_equal(P[1].obs, f(0, 0, 1))  # first frame repeated
    np.testing.assert_array_equal(P[1].next_obs, f(1, 2, 3))
    assert not P[1].done
    # adversary: sign flipped, spans protagonist steps, cut by termination at slot 4
    assert A[2].ret == pytest.approx(-(4 + 0.5 * 8 + 0.25 * 16))
    assert A[2].discount == 0.0 and A[2].done
    np.testing.assert_array_equal(A[2].next_obs, f(3, 4, 5))  # final obs slot
    # termination: discount 0
    assert P[3].ret == pytest.approx(8) and P[3].discount == pytest.approx(0.5) and not P[3].done
    assert P[4].ret == pytest.approx(16) and P[4].discount == 0.0 and P[4].done
    # new episode: stack of the first obs is the first frame three times
    np.testing.assert_array_equal(P[6].obs, f(6, 6, 6))
    assert P[6].ret == pytest.approx(1 + 0.5 * 2) and P[6].discount == pytest.approx(0.25)
    np.testing.assert_array_equal(P[6].next_obs, f(6, 7, 8))
    # adversary step cut by truncation: bootstraps from the final obs
    assert A[7].ret == pytest.approx(-(2 + 0.5 * 4)) and A[7].discount == pytest.approx(0.25)
    assert not A[7].done
    np.testing.assert_array_equal(A[7].obs, f(6, 6, 7))
    np.testing.assert_array_equal(A[7].next_obs, f(7, 8, 9))
    assert P[8].ret == pytest.approx(4) and P[8].discount == pytest.approx(0.5) and not P[8].done
    np.testing.assert_array_equal(P[8].next_obs, f(7, 8, 9))
    # first step after an auto-reset slot starts a fresh stack
    np.testing.assert_array_equal(P[10].obs, f(10, 10, 10))
    np.testing.assert_array_equal(P[11].obs, f(10, 10, 11))
    for tr in list(P.values()) + list(A.values()):
        assert tr.obs.dtype == np.int32 and tr.ret.dtype == np.float32 and tr.discount.dtype == np.float32


def _random_trajectory(n, T, xi, m, k_pert, seed):
    """Per-env episodes with next-step auto-reset; actors from Xi. Python reference history."""
    r = np.random.default_rng(seed)
    hist = [[] for _ in range(n)]
    steps = []
    ended = np.zeros(n, bool)
    first = np.ones(n, bool)
    for g in range(T):
        who = int(actor_at(g, Turns(xi, m, k_pert, ADVERSARY)))
        row = dict(frame=[], action=[], reward=[], terminated=[], truncated=[], actor=[], first=[])
        for e in range(n):
            if ended[e]:
                a, rew, te, tr, fi = -1, 0.0, False, False, False
                ended[e], first[e] = False, True
            else:
                a, rew = who, float(r.normal())
                te, tr = bool(r.random() < 0.05), bool(r.random() < 0.05)
                fi = bool(first[e])
                first[e] = False
                ended[e] = te or tr
            hist[e].append(dict(actor=a, reward=rew, term=te, trunc=tr, first=fi))
            for key, v in zip(row, (1000 * e + g + 1, g, rew, te, tr, a, fi)):
                row[key].append(v)
        steps.append(dict(frame=jnp.asarray(np.array(row["frame"])[:, None], jnp.int32),
                          action=jnp.asarray(row["action"], jnp.int32),
                          reward=jnp.asarray(row["reward"], jnp.float32),
                          terminated=jnp.asarray(row["terminated"]), truncated=jnp.asarray(row["truncated"]),
                          actor=jnp.asarray(row["actor"], jnp.int32), first=jnp.asarray(row["first"])))
    return steps, hist


def _reference(hist_e, g, agent, H, S, gamma, live_from, T):
    """Python-loop reference transition of global step g, or None if not sampleable."""
    if hist_e[g]["actor"] != agent or g > T - 1 - H or g < live_from:
        return None
    sign = -1.0 if agent == 1 else 1.0
    ret, d, term = 0.0, None, False
    for j in range(H):
        ret += gamma ** j * sign * hist_e[g + j]["reward"]
        if hist_e[g + j]["term"] or hist_e[g + j]["trunc"]:
            d, term = j + 1, hist_e[g + j]["term"]
            break
        if hist_e[g + j + 1]["actor"] == agent:
            d = j + 1
            break
    if d is None:
        return None

    def stack(s):
        out, cur = [], s
        for o in range(S):
            out.append(cur)
            if hist_e[cur]["first"] or o == S - 1:
                out += [cur] * (S - 1 - o)
                break
            cur -= 1
        return out[::-1]

    st = stack(g)
    if min(st) < live_from:
        return None
    return dict(obs=st, next_obs=stack(g + d), ret=ret, discount=0.0 if term else gamma ** d, done=term)


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_wraparound_matches_reference_and_reads_only_live_frames(tf):
    n, L, S, H, gamma, T = 2, 24, 4, 5, 0.9, 61
    rb = make_replay(n, n * L, (1,), jnp.int32, stack=S, horizon=H, gamma=gamma, batch_size=256)
    steps, hist = _random_trajectory(n, T, xi=10, m=3, k_pert=1, seed=1)
    st = _fill(rb, steps)
    live_from = T - L
    for agent in (0, 1):
        ref = {(e, g): _reference(hist[e], g, agent, H, S, gamma, live_from, T) for e in range(n) for g in range(T)}
        ref = {k: v for k, v in ref.items() if v is not None}
        assert int(rb.num_sampleable(st, agent)) == len(ref)
        assert bool(rb.can_sample(st, agent)) == (len(ref) >= 256)
        sample = tf(rb.sample)
        seen = set()
        for i in range(6):
            tr = jax.tree.map(np.asarray, sample(st, jax.random.key(10 * agent + i), agent))
            for b in range(256):
                e, g = int(tr.obs[b, -1]) // 1000, int(tr.action[b])
                assert (e, g) in ref, f"agent {agent} sampled unsampleable step {g} of env {e}"
                want = ref[(e, g)]
                # every frame read is live and from the right env
                frames = np.concatenate([tr.obs[b], tr.next_obs[b]])
                assert np.all(frames // 1000 == e) and np.all(frames % 1000 - 1 >= live_from)
                np.testing.assert_array_equal(tr.obs[b] % 1000 - 1, want["obs"])
                np.testing.assert_array_equal(tr.next_obs[b] % 1000 - 1, want["next_obs"])
                assert tr.ret[b] == pytest.approx(want["ret"], rel=1e-5, abs=1e-5)
                assert tr.discount[b] == pytest.approx(want["discount"], rel=1e-6)
                assert bool(tr.done[b]) == want["done"]
                seen.add((e, g))
        assert len(seen) > 0.9 * len(ref)  # uniform over all sampleable slots


def test_can_sample_threshold_and_empty():
    rb = make_replay(1, 32, (1,), jnp.int32, stack=2, horizon=2, gamma=0.9, batch_size=3)
    st = rb.init()
    assert not bool(rb.can_sample(st, 0)) and int(rb.num_sampleable(st, 0)) == 0
    counts = []
    for g in range(6):
        s = _step(1, g, 0, 1.0, first=(g == 0))
        st = rb.add(st, s["frame"], s["action"], s["reward"], s["terminated"], s["truncated"], s["actor"], s["first"])
        counts.append(int(rb.num_sampleable(st, 0)))
    assert counts == [0, 0, 1, 2, 3, 4]  # newest `horizon` slots wait for their span
    assert not bool(rb.can_sample(st, 1))


def test_pixel_memory_frames_stored_once():
    rb = make_replay(8, 100_000, (84, 84, 3), jnp.uint8, stack=4, horizon=12, gamma=0.99, batch_size=32)
    shapes = jax.eval_shape(rb.init)
    assert shapes.frames.shape == (8, 12_500, 84, 84, 3) and shapes.frames.dtype == jnp.uint8
    total = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes))
    assert shapes.frames.size == 100_000 * 84 * 84 * 3  # 2.12 GB of uint8, once
    assert total < 1.01 * 100_000 * 84 * 84 * 3
    assert rb.obs_shape == (84, 84, 12)
    tr = jax.eval_shape(rb.sample, shapes, jax.random.key(0), 0)
    assert tr.obs.shape == (32, 84, 84, 12) and tr.obs.dtype == jnp.uint8
    assert tr.next_obs.shape == (32, 84, 84, 12) and tr.action.shape == (32,)


def test_pixel_stack_channel_order_small():
    rb = make_replay(1, 16, (2, 2, 3), jnp.uint8, stack=2, horizon=1, gamma=0.9, batch_size=8)
    st = rb.init()
    for g in range(4):
        fr = jnp.full((1, 2, 2, 3), 10 * g, jnp.uint8) + jnp.arange(3, dtype=jnp.uint8)
        st = rb.add(st, fr, jnp.array([g]), jnp.zeros(1), jnp.zeros(1, bool), jnp.zeros(1, bool),
                    jnp.zeros(1, jnp.int32), jnp.array([g == 0]))
    tr = rb.sample(st, jax.random.key(0), 0)
    for b in range(8):
        g = int(tr.action[b])
        prev = max(g - 1, 0)
        np.testing.assert_array_equal(np.asarray(tr.obs[b, 0, 0]), [10 * prev, 10 * prev + 1, 10 * prev + 2, 10 * g, 10 * g + 1, 10 * g + 2])


@pytest.mark.parametrize("kwargs,match", [
    (dict(num_envs=0), "num_envs"), (dict(capacity=10), "slots per env"), (dict(stack=0), "stack"),
    (dict(gamma=1.5), "gamma"), (dict(frame_shape=(84, -1)), "frame_shape"),
    (dict(frame_dtype="notadtype"), "frame_dtype"), (dict(batch_size=2.0), "batch_size"),
])
def test_bad_arguments(kwargs, match):
    args = dict(num_envs=2, capacity=100, frame_shape=(3,), frame_dtype=jnp.float32, stack=1,
                horizon=4, gamma=0.99, batch_size=8)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        make_replay(**args)


def test_add_checks_shapes_and_dtypes():
    rb = make_replay(2, 20, (3,), jnp.uint8, stack=1, horizon=2, gamma=0.9, batch_size=2)
    st = rb.init()
    z = jnp.zeros(2)
    with pytest.raises(ValueError, match="frame"):
        rb.add(st, jnp.zeros((2, 3), jnp.float32), z, z, z, z, z, z)
    with pytest.raises(ValueError, match="reward"):
        rb.add(st, jnp.zeros((2, 3), jnp.uint8), z, jnp.zeros(3), z, z, z, z)


def test_sample_deterministic_per_key():
    rb = make_replay(1, 32, (1,), jnp.int32, stack=3, horizon=4, gamma=0.5, batch_size=16)
    st = _fill(rb, _hand_trajectory())
    a, b = rb.sample(st, jax.random.key(0), 0), rb.sample(st, jax.random.key(0), 0)
    c = rb.sample(st, jax.random.key(1), 0)
    np.testing.assert_array_equal(a.action, b.action)
    assert not np.array_equal(a.action, c.action)

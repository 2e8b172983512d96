"""Tests for rararl_jax.agent.replay on hand-built trajectories and against a plain-Python reference.

Frames carry their identity: in the state layout a frame is ``[1000 * env + step + 1]``; in the pixel
layout (uint8) it is ``[step + 1, env + 1, 7]`` at every pixel. So every sampled stack tells which
slots of which env it read.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rararl_jax.agent import make_replay
from rararl_jax.agent.replay import Step, frames_needed
from rararl_jax.schedule import ADVERSARY, PROTAGONIST, Turns, actor_at

TRANSFORMS = [pytest.param(lambda f: f, id="eager"), pytest.param(jax.jit, id="jit")]


def _fill(rb, steps):
    st = rb.init()
    add = jax.jit(rb.add)
    for s in steps:
        st = add(st, s)
    return st


def _frame(kind, env, g):
    if kind == "pixels":
        return np.broadcast_to(np.array([g + 1, env + 1, 7], np.uint8), (2, 2, 3))
    return np.array([1000 * env + g + 1], np.float32)


def _ids(kind, x):
    """(env, step) of every frame of a stack: state [S] -> [S] pairs; pixels [2, 2, 3S] -> [S] pairs."""
    if kind == "pixels":
        px = np.asarray(x)[0, 0].reshape(-1, 3)
        assert np.all(np.asarray(x) == np.asarray(x)[:1, :1]) and np.all(px[:, 2] == 7)
        return px[:, 1].astype(int) - 1, px[:, 0].astype(int) - 1
    v = np.asarray(x).astype(int)
    return v // 1000, v % 1000 - 1


def _step(n, g, actor, reward, term=False, trunc=False, first=False, kind="state"):
    return Step(frame=jnp.asarray(np.stack([_frame(kind, e, g) for e in range(n)])),
                first=jnp.full(n, first), action=jnp.full(n, g, jnp.int32),
                reward=jnp.full(n, reward, jnp.float32), terminated=jnp.full(n, term),
                truncated=jnp.full(n, trunc), actor=jnp.full(n, actor, jnp.int32))


def _hand_trajectory():
    # step: actor, reward, term, trunc, first   (P=0, A=1, -1 = auto-reset step)
    rows = [(0, 1, 0, 0, 1), (0, 2, 0, 0, 0), (1, 4, 0, 0, 0), (0, 8, 0, 0, 0), (0, 16, 1, 0, 0),
            (-1, 0, 0, 0, 0), (0, 1, 0, 0, 1), (1, 2, 0, 0, 0), (0, 4, 0, 1, 0), (-1, 0, 0, 0, 0),
            (0, 1, 0, 0, 1)] + [(0, 0, 0, 0, 0)] * 6
    return [_step(1, g, a, r, bool(te), bool(tr), bool(f)) for g, (a, r, te, tr, f) in enumerate(rows)]


def _collect(rb, st, agent, tf, draws=4, seed=0):
    """Sample repeatedly; map action (= global step) -> one transition (as numpy)."""
    sample = tf(lambda s, k: rb.sample(s, k, agent))
    out = {}
    for i in range(draws):
        tr = jax.tree.map(np.asarray, sample(st, jax.random.key(seed + i)))
        for b in range(tr.action.shape[0]):
            item = jax.tree.map(lambda x: x[b], tr)
            g = int(item.action)
            if g in out:  # same transition -> identical content
                np.testing.assert_array_equal(out[g].obs, item.obs)
                assert out[g].ret == item.ret
            out[g] = item
    return out


@pytest.mark.parametrize("tf", TRANSFORMS)
def test_hand_built_returns_discounts_and_stacks(tf):
    rb = make_replay(1, 32, 32, (PROTAGONIST, ADVERSARY), (1,), jnp.float32, stack=3, horizon=4, gamma=0.5,
                     batch_size=128)
    st = _fill(rb, _hand_trajectory())
    P = _collect(rb, st, PROTAGONIST, tf)
    A = _collect(rb, st, ADVERSARY, tf)
    # each agent holds only its own steps, written when their span ends (the open step 16 is not held)
    assert sorted(A) == [2, 7] and int(rb.num_held(st, ADVERSARY)) == 2
    assert sorted(P) == [0, 1, 3, 4, 6, 8, 10, 11, 12, 13, 14, 15] and int(rb.num_held(st, PROTAGONIST)) == 12
    f = lambda *gs: np.array(gs, np.float32) + 1  # frame ids of global steps
    # protagonist just before the adversary's turn: spans the adversary step
    assert P[1].ret == pytest.approx(2 + 0.5 * 4) and P[1].discount == pytest.approx(0.25)
    np.testing.assert_array_equal(P[1].obs, f(0, 0, 1))  # first frame repeated
    np.testing.assert_array_equal(P[1].next_obs, f(1, 2, 3))
    assert not P[1].done
    # adversary: sign flipped, spans protagonist steps, cut by termination at step 4
    assert A[2].ret == pytest.approx(-(4 + 0.5 * 8 + 0.25 * 16))
    assert A[2].discount == 0.0 and A[2].done
    np.testing.assert_array_equal(A[2].next_obs, f(3, 4, 5))  # the final obs's slot
    assert P[3].ret == pytest.approx(8) and P[3].discount == pytest.approx(0.5) and not P[3].done
    assert P[4].ret == pytest.approx(16) and P[4].discount == 0.0 and P[4].done  # termination: discount 0
    # new episode: the stack of the first obs is the first frame three times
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
    # first step after an auto-reset step starts a fresh stack
    np.testing.assert_array_equal(P[10].obs, f(10, 10, 10))
    np.testing.assert_array_equal(P[11].obs, f(10, 10, 11))
    for tr in list(P.values()) + list(A.values()):
        assert tr.obs.dtype == np.float32 and tr.ret.dtype == np.float32 and tr.discount.dtype == np.float32


def _random_trajectory(n, T, turns, seed, kind, p_end=0.05):
    """Per-env episodes with next-step auto-reset, actors from Xi; the Step list and a Python history."""
    r = np.random.default_rng(seed)
    hist = [[] for _ in range(n)]
    steps = []
    ended, first = np.zeros(n, bool), np.ones(n, bool)
    for g in range(T):
        who = int(actor_at(g, turns))
        cols = []
        for e in range(n):
            if ended[e]:
                a, rew, te, tr, fi = -1, 0.0, False, False, False
                ended[e], first[e] = False, True
            else:
                a, rew = who, float(r.normal())
                te, tr = bool(r.random() < p_end), bool(r.random() < p_end)
                fi, first[e] = bool(first[e]), False
                ended[e] = te or tr
            hist[e].append(dict(actor=a, reward=rew, term=te, trunc=tr, first=fi))
            cols.append((_frame(kind, e, g), fi, g, rew, te, tr, a))
        frame, fi, act, rew, te, tr, a = zip(*cols)
        steps.append(Step(frame=jnp.asarray(np.stack(frame)), first=jnp.asarray(fi),
                          action=jnp.asarray(act, jnp.int32), reward=jnp.asarray(rew, jnp.float32),
                          terminated=jnp.asarray(te), truncated=jnp.asarray(tr), actor=jnp.asarray(a, jnp.int32)))
    return steps, hist


def _reference(hist, agent, T, H, S, gamma, capacity, frame_slots):
    """The agent's held transitions by (env, step), from the definition (look ahead from each own step)."""
    sign = -1.0 if agent == ADVERSARY else 1.0
    closed = []
    for e, h in enumerate(hist):
        for g in range(T):
            if h[g]["actor"] != agent:
                continue
            ret, end, term = 0.0, None, False
            for j in range(g, T):
                ret += gamma ** (j - g) * sign * h[j]["reward"]
                if h[j]["term"] or h[j]["trunc"]:
                    end, term = j + 1, h[j]["term"]  # s' is the final obs, at the auto-reset step
                    break
                if j + 1 < T and h[j + 1]["actor"] == agent:
                    end = j + 1
                    break
            if end is None or end > T - 1 or end - g > H:  # still open, or longer than the horizon
                continue
            closed.append((end, e, g, ret, 0.0 if term else gamma ** (end - g), term))
    closed.sort()  # written in the order the spans ended, envs in order within a step
    threshold = T - frame_slots + S - 1 + H  # held: frames still in the ring (module docstring)
    held = [c for c in closed[-capacity:] if c[0] >= threshold]

    def stack(e, s):
        out = [s]
        while len(out) < S:
            out.append(out[-1] if hist[e][out[-1]]["first"] else out[-1] - 1)
        return out[::-1]

    return {(e, g): dict(obs=stack(e, g), next_obs=stack(e, end), ret=ret, discount=disc, done=term)
            for end, e, g, ret, disc, term in held}


@pytest.mark.parametrize("tf", TRANSFORMS)
@pytest.mark.parametrize("kind", ["state", "pixels"])
@pytest.mark.parametrize("capped", [False, True], ids=["full-frame-ring", "capped-frame-ring"])
def test_random_trajectories_match_the_python_reference(tf, kind, capped):
    """Wrap-around of both rings, episode ends by termination and truncation, Xi turns: every sampled
    transition is one the reference holds, with its stacks, return, discount and done; the count held
    is the reference's; every frame read is live; sampling covers what is held."""
    n, T, H, gamma, C = 2, 150, 5, 0.9, 40
    S = 3 if kind == "pixels" else 1
    turns = Turns(10, 3, 1, ADVERSARY)
    F = 30 if capped else frames_needed(C, 1 / 4, n, H, S, slack=0.5)  # slack: episodes of ~10 steps
    frame_shape, dtype = ((2, 2, 3), jnp.uint8) if kind == "pixels" else ((1,), jnp.float32)
    rb = make_replay(n, F, C, (PROTAGONIST, ADVERSARY), frame_shape, dtype, stack=S, horizon=H, gamma=gamma,
                     batch_size=256)
    steps, hist = _random_trajectory(n, T, turns, seed=1, kind=kind)
    st = _fill(rb, steps)
    for agent in (PROTAGONIST, ADVERSARY):
        ref = _reference(hist, agent, T, H, S, gamma, C, F)
        assert int(rb.num_held(st, agent)) == len(ref) > 0
        if not capped:
            assert len(ref) == C  # a ring as long as frames_needed holds every entry of a full ring
        sample = tf(lambda s, k: rb.sample(s, k, agent))
        seen = set()
        for i in range(4):
            tr = jax.tree.map(np.asarray, sample(st, jax.random.key(10 * agent + i)))
            for b in range(256):
                env, step = _ids(kind, tr.obs[b])
                e, g = int(env[-1]), int(tr.action[b])
                assert (e, g) in ref, f"agent {agent} sampled step {g} of env {e}, which it does not hold"
                want = ref[(e, g)]
                n_env, n_step = _ids(kind, tr.next_obs[b])
                assert np.all(env == e) and np.all(n_env == e)
                assert min(step.min(), n_step.min()) >= T - F  # only live frames
                assert step.tolist() == want["obs"] and n_step.tolist() == want["next_obs"]
                assert tr.ret[b] == pytest.approx(want["ret"], rel=1e-5, abs=1e-5)
                assert tr.discount[b] == pytest.approx(want["discount"], rel=1e-6)
                assert bool(tr.done[b]) == want["done"]
                seen.add((e, g))
        assert len(seen) == len(ref)  # 1024 draws cover every held transition


def test_each_agent_keeps_its_own_capacity():
    """The adversary acts once in m + n = 11 steps: it still holds its newest C own transitions, which
    reach ~11 C / N steps back (a shared ring of C steps would hold only ~C / 11 of them)."""
    n, C, T = 2, 30, 400
    turns = Turns(0, 10, 1, ADVERSARY)
    F = frames_needed(C, 1 / 11, n, 12, 1)
    rb = make_replay(n, F, C, (PROTAGONIST, ADVERSARY), (1,), jnp.float32, 1, 12, 0.99, 512)
    steps, _ = _random_trajectory(n, T, turns, seed=3, kind="state", p_end=0.0)
    st = _fill(rb, steps)
    assert int(rb.num_held(st, ADVERSARY)) == int(rb.num_held(st, PROTAGONIST)) == C
    adv = np.asarray(rb.sample(st, jax.random.key(0), ADVERSARY).action)
    pro = np.asarray(rb.sample(st, jax.random.key(0), PROTAGONIST).action)
    own = [g for g in range(T) if int(actor_at(g, turns)) == ADVERSARY]
    assert set(adv) == set(own[-C // n - 1:-1])  # its last C // n turns in both envs (the newest is open)
    assert adv.min() < T - 11 * (C // n) + 11 and pro.min() >= T - C  # far older than the protagonist's


def test_sampling_is_uniform_over_held_entries():
    n, C = 1, 40
    rb = make_replay(n, 200, C, (PROTAGONIST,), (1,), jnp.float32, 1, 2, 0.9, 64)
    steps = [_step(1, g, 0, 1.0, first=(g == 0)) for g in range(100)]
    st = _fill(rb, steps)
    assert int(rb.num_held(st, PROTAGONIST)) == C
    draw = jax.jit(jax.vmap(lambda k: rb.sample(st, k, PROTAGONIST).action))
    actions = np.asarray(draw(jax.random.split(jax.random.key(0), 200))).ravel()
    counts = np.bincount(actions - 59, minlength=C)  # the newest 40 closed steps: 59..98
    assert counts.sum() == actions.size and len(counts) == C
    expected = actions.size / C
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 80.0  # chi-square with 39 dof: P(> 80) < 1e-4


def test_can_sample_threshold_and_empty():
    rb = make_replay(1, 32, 32, (PROTAGONIST, ADVERSARY), (1,), jnp.float32, stack=2, horizon=2, gamma=0.9,
                     batch_size=3)
    st = rb.init()
    assert not bool(rb.can_sample(st, PROTAGONIST)) and int(rb.num_held(st, PROTAGONIST)) == 0
    counts = []
    for g in range(6):
        st = rb.add(st, _step(1, g, 0, 1.0, first=(g == 0)))
        counts.append(int(rb.num_held(st, PROTAGONIST)))
    assert counts == [0, 1, 2, 3, 4, 5]  # a transition is held once its span ends (the next own step)
    assert [bool(rb.can_sample(st, a)) for a in (PROTAGONIST, ADVERSARY)] == [True, False]


def test_pixel_memory_frames_stored_once():
    """Frames once (uint8), the transitions' index rings small beside them."""
    F = frames_needed(100_000, 10 / 11, 16, 12, 4)
    rb = make_replay(16, F, 100_000, (PROTAGONIST, ADVERSARY), (84, 84, 3), jnp.uint8, stack=4, horizon=12,
                     gamma=0.99, batch_size=32)
    shapes = jax.eval_shape(rb.init)
    assert shapes.frames.shape == (16, F, 84, 84, 3) and shapes.frames.dtype == jnp.uint8
    frame_bytes = shapes.frames.size
    assert 1.1e5 < shapes.frames.size / (84 * 84 * 3) < 1.14e5  # 100k protagonist steps + 10% adversary
    total = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes))
    assert total < 1.01 * frame_bytes
    assert rb.obs_shape == (84, 84, 12)
    tr = jax.eval_shape(lambda s, k: rb.sample(s, k, ADVERSARY), shapes, jax.random.key(0))
    assert tr.obs.shape == (32, 84, 84, 12) and tr.obs.dtype == jnp.uint8
    assert tr.next_obs.shape == (32, 84, 84, 12) and tr.action.shape == (32,)


def test_pixel_stack_channel_order_small():
    rb = make_replay(1, 16, 16, (PROTAGONIST,), (2, 2, 3), jnp.uint8, stack=2, horizon=1, gamma=0.9, batch_size=8)
    st = rb.init()
    for g in range(4):
        fr = jnp.full((1, 2, 2, 3), 10 * g, jnp.uint8) + jnp.arange(3, dtype=jnp.uint8)
        st = rb.add(st, Step(frame=fr, first=jnp.array([g == 0]), action=jnp.array([g]), reward=jnp.zeros(1),
                             terminated=jnp.zeros(1, bool), truncated=jnp.zeros(1, bool),
                             actor=jnp.zeros(1, jnp.int32)))
    tr = rb.sample(st, jax.random.key(0), PROTAGONIST)
    for b in range(8):
        g = int(tr.action[b])
        prev = max(g - 1, 0)
        np.testing.assert_array_equal(np.asarray(tr.obs[b, 0, 0]),
                                      [10 * prev, 10 * prev + 1, 10 * prev + 2, 10 * g, 10 * g + 1, 10 * g + 2])


@pytest.mark.parametrize("kwargs,match", [
    (dict(num_envs=0), "num_envs"), (dict(frame_slots=5), "frame_slots"), (dict(capacity=0), "capacity"),
    (dict(stack=0), "stack"), (dict(gamma=1.5), "gamma"), (dict(frame_shape=(84, -1)), "frame_shape"),
    (dict(frame_dtype="notadtype"), "frame_dtype"), (dict(batch_size=2.0), "batch_size"),
    (dict(agents=()), "agents"), (dict(agents=(0, 0)), "agents"), (dict(agents=(2,)), "agents"),
])
def test_bad_arguments(kwargs, match):
    args = dict(num_envs=2, frame_slots=50, capacity=100, agents=(0, 1), frame_shape=(3,), frame_dtype=jnp.float32,
                stack=1, horizon=4, gamma=0.99, batch_size=8)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        make_replay(**args)


def test_add_checks_shapes_and_dtypes_and_sample_checks_the_agent():
    rb = make_replay(2, 20, 20, (ADVERSARY,), (3,), jnp.uint8, stack=1, horizon=2, gamma=0.9, batch_size=2)
    st = rb.init()
    z = jnp.zeros(2)
    step = Step(frame=jnp.zeros((2, 3), jnp.uint8), first=z, action=z, reward=z, terminated=z, truncated=z, actor=z)
    rb.add(st, step)
    with pytest.raises(ValueError, match="frame"):
        rb.add(st, step.replace(frame=jnp.zeros((2, 3), jnp.float32)))
    with pytest.raises(ValueError, match="reward"):
        rb.add(st, step.replace(reward=jnp.zeros(3)))
    with pytest.raises(ValueError, match="actor 0 has no transitions"):
        rb.sample(st, jax.random.key(0), PROTAGONIST)


def test_sample_deterministic_per_key():
    rb = make_replay(1, 32, 32, (PROTAGONIST, ADVERSARY), (1,), jnp.float32, stack=3, horizon=4, gamma=0.5,
                     batch_size=16)
    st = _fill(rb, _hand_trajectory())
    a, b = rb.sample(st, jax.random.key(0), 0), rb.sample(st, jax.random.key(0), 0)
    c = rb.sample(st, jax.random.key(1), 0)
    np.testing.assert_array_equal(a.action, b.action)
    assert not np.array_equal(a.action, c.action)

"""What a config builds: agents (a scripted protagonist), each agent's epsilon clock, the replay's memory."""

import jax
import numpy as np
import pytest

from rararl_jax import build
from rararl_jax.config import load_config
from rararl_jax.schedule import ADVERSARY, PROTAGONIST

TRANSFORMS = [pytest.param(lambda f: f, id="eager"), pytest.param(jax.jit, id="jit")]


@pytest.mark.parametrize("tf", TRANSFORMS)
@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper_state", "paper"])
def test_the_adversary_explores_on_its_own_clock_and_finishes_well_inside_the_run(tf, scale):
    cfg = load_config("bsdqnadvriskaverse", scale)
    t, xi, total = cfg.train, cfg.schedule.xi, cfg.train.total_steps
    prot, adv = build.learner_spec(cfg, PROTAGONIST).epsilon, build.learner_spec(cfg, ADVERSARY).epsilon
    eps = lambda e, step: float(tf(e)(np.int32(step)))  # noqa: E731
    # the protagonist: from step 0
    assert eps(prot, t.eps_begin) == pytest.approx(t.eps_start, abs=1e-6) and eps(prot, t.eps_finish) == pytest.approx(t.eps_end, abs=1e-6)
    # the adversary: eps_start until its first turn (xi) plus its begin, linear to eps_end, then greedy
    assert eps(adv, 0) == eps(adv, xi) == eps(adv, xi + t.adversary_eps_begin) == pytest.approx(t.eps_start, abs=1e-6)
    mid = xi + (t.adversary_eps_begin + t.adversary_eps_finish) // 2
    assert eps(adv, mid) == pytest.approx((t.eps_start + t.eps_end) / 2, abs=1e-3)
    assert eps(adv, xi + t.adversary_eps_finish) == pytest.approx(t.eps_end, abs=1e-6)
    assert eps(adv, total) == pytest.approx(t.eps_end, abs=1e-6)
    # ... and acts greedily for at least 40% of its steps in every preset
    assert xi + t.adversary_eps_finish <= total - 0.4 * (total - xi)


def test_a_scripted_protagonist_is_a_fixed_agent():
    cfg = load_config("advscripted", "smoke")
    agents = build.agents(cfg)
    assert not agents.protagonist.learns and agents.protagonist.policy is not None
    assert [a.name for a in agents.learners] == ["adversary"]
    assert agents.perturber.risk_sign == 1.0 and agents.perturber.config.risk_lambda == pytest.approx(0.1)
    assert set(build.default_hparams(cfg)) == {"adversary"}
    ref = load_config("bsdqnadvriskaverse", "smoke")
    assert cfg.adversary == ref.adversary and cfg.train == ref.train and cfg.schedule.xi == ref.schedule.xi


def _replay_bytes(cfg):
    env = build.build_env(cfg)
    rb = build.build_replay(cfg, env)
    shapes = jax.eval_shape(rb.init)
    return shapes, sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes)), rb


def test_frame_ring_length_per_agent_capacity():
    """Derived: long enough for the agent that acts least (the adversary, 1 step in m + n = 11) to hold
    its whole ring; a protagonist alone needs ~capacity / N slots per env."""
    adv, alone = load_config("bsdqnadvriskaverse", "paper_state"), load_config("bsdqn", "paper_state")
    n, c = adv.env.num_envs, adv.train.replay_capacity
    assert 11 * c / n < build.frame_slots(adv) < 11 * c / n * 1.03
    assert c / n < build.frame_slots(alone) < c / n * 1.03
    capped = load_config("bsdqnadvriskaverse", "paper_state", ["train.frame_capacity=160000"])
    assert build.frame_slots(capped) == 10_000


def test_memory_of_the_presets_per_seed():
    """docs/architecture.md quotes these: state (paper_state, 34 floats) ~159 MB per seed with every transition of
    both agents; pixels (paper) capped at 400k frames, 8.5 GB per seed (24 GB uncapped)."""
    state = load_config("bsdqnadvriskaverse", "paper_state")
    shapes, total, rb = _replay_bytes(state)
    obs = build.build_env(state).observation_size
    frames = shapes.frames.shape[0] * shapes.frames.shape[1]
    assert shapes.frames.shape[2:] == (obs,) and rb.layout.capacity == 100_000 and rb.layout.agents == (0, 1)
    per_frame = obs * 4 + 1  # float32 features and the `first` flag
    assert frames * per_frame < total < frames * per_frame + 2 * 100_000 * 32 and total < 165e6
    pixels = load_config("bsdqnadvriskaverse", "paper")
    assert pixels.train.frame_capacity == 400_000
    shapes, total, rb = _replay_bytes(pixels)
    assert shapes.frames.shape == (16, 25_000, 84, 84, 3) and rb.obs_shape == (84, 84, 12)
    assert 8.4e9 < total < 8.6e9
    uncapped = build.frame_slots(load_config("bsdqnadvriskaverse", "paper", ["train.frame_capacity=0"]), stack=4)
    assert 23e9 < uncapped * 16 * 84 * 84 * 3 < 24.5e9

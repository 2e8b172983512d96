"""Config loading, overrides and validation."""

import dataclasses

import pytest
import yaml

from rararl_jax.config import (
    CONFIG_NAMES,
    REFERENCE_CONFIGS,
    SCALE_NAMES,
    ConfigError,
    load_config,
    load_saved_config,
    save_config,
)


@pytest.mark.parametrize("name", CONFIG_NAMES + REFERENCE_CONFIGS)
@pytest.mark.parametrize("scale", SCALE_NAMES)
def test_every_config_and_scale_loads(name, scale):
    c = load_config(name, scale)
    assert c.name == name and c.scale == scale
    assert c.chunk_iters >= 1 and c.num_chunks >= 1


def test_algorithm_fields_follow_the_paper():
    paper = {n: load_config(n, "paper") for n in CONFIG_NAMES}
    assert paper["dqn"].protagonist.num_heads == 1
    assert all(paper[n].protagonist.num_heads == 10 for n in CONFIG_NAMES[1:])
    assert paper["bsdqnrand"].schedule.perturbation == "random"
    assert paper["bsdqnadv"].schedule.perturbation == "adversary"
    assert paper["bsdqnrandriskaverse"].protagonist.risk_lambda == 0.1
    assert paper["bsdqnadvriskaverse"].adversary.risk_lambda == 0.1
    assert paper["bsdqnadv"].protagonist.risk_lambda == 0.0
    c = paper["bsdqnadvriskaverse"]
    assert (c.schedule.xi, c.schedule.m, c.schedule.n) == (550_000, 10, 1)
    assert c.train.batch_size == 32 and c.train.target_period == 1000
    assert c.train.replay_capacity == 100_000 and c.train.gamma == 0.99
    assert c.protagonist.learning_rate == 1e-4
    assert (c.train.eps_begin, c.train.eps_finish, c.train.eps_end) == (10_000, 500_000, 0.02)


def test_the_six_and_the_reference():
    assert CONFIG_NAMES == ("dqn", "bsdqn", "bsdqnrand", "bsdqnrandriskaverse", "bsdqnadv", "bsdqnadvriskaverse")
    assert REFERENCE_CONFIGS == ("advscripted",)
    ref, adv = load_config("advscripted", "cpu"), load_config("bsdqnadvriskaverse", "cpu")
    assert ref.schedule.protagonist == "scripted" and not ref.learns_protagonist and ref.learns_adversary
    assert adv.schedule.protagonist == "learned" and adv.learns_protagonist
    assert ref.adversary == adv.adversary and ref.schedule.perturbation == "adversary"


def test_paper_state_preset_has_the_papers_schedule():
    c = load_config("bsdqnadvriskaverse", "paper_state")
    assert c.env.obs_type == "state" and c.env.max_steps == 1000
    assert (c.schedule.xi, c.schedule.m, c.schedule.n, c.train.total_steps) == (550_000, 10, 1, 1_500_000)
    assert (c.train.replay_capacity, c.train.frame_capacity) == (100_000, 0)  # per agent, frames derived
    assert (c.train.eps_begin, c.train.eps_finish, c.train.eps_end) == (10_000, 500_000, 0.02)
    assert (c.train.adversary_eps_begin, c.train.adversary_eps_finish) == (10_000, 500_000)
    assert (c.train.target_period, c.train.train_every, c.train.learning_starts) == (1000, 4, 10_000)
    assert c.train.batch_size == 32 and c.protagonist.num_heads == 10 and c.protagonist.learning_rate == 1e-4


def test_scales_change_sizes_not_the_algorithm():
    for name in CONFIG_NAMES:
        p, s = load_config(name, "paper"), load_config(name, "smoke")
        for agent in ("protagonist", "adversary"):
            a, b = getattr(p, agent), getattr(s, agent)
            assert (a.num_heads, a.risk_lambda, a.mask_rate, a.heads_per_update) == (
                b.num_heads, b.risk_lambda, b.mask_rate, b.heads_per_update)
        assert p.schedule.perturbation == s.schedule.perturbation


def test_set_overrides_and_types():
    c = load_config("bsdqn", "smoke", ["train.gamma=0.9", "protagonist.mlp_features=[8, 8]",
                                       "env.obs_type=pixels", "seed=3"])
    assert c.train.gamma == 0.9 and c.protagonist.mlp_features == (8, 8)
    assert c.env.obs_type == "pixels" and c.seed == 3
    assert isinstance(load_config("bsdqn", "smoke", ["train.gamma=1"]).train.gamma, float)


@pytest.mark.parametrize(
    "args, match",
    [
        (("nope", "cpu", ()), "unknown config 'nope'; allowed: dqn"),
        (("dqn", "huge", ()), "unknown scale 'huge'"),
        (("dqn", "cpu", ("train.bogus=1",)), "unknown config key 'train.bogus'"),
        (("dqn", "cpu", ("bogus.x=1",)), "unknown config section 'bogus'"),
        (("dqn", "cpu", ("train.batch_size=abc",)), "'train.batch_size' must be an integer"),
        (("dqn", "cpu", ("train.batch_size=1.5",)), "'train.batch_size' must be an integer"),
        (("dqn", "cpu", ("env.num_envs=-4",)), "'env.num_envs' must be > 0"),
        (("dqn", "cpu", ("env.obs_type=rgb",)), "must be one of pixels, state"),
        (("dqn", "cpu", ("train.gamma=2",)), "'train.gamma' must be in"),
        (("dqn", "cpu", ("protagonist.heads_per_update=2",)), "heads_per_update"),
        (("dqn", "cpu", ("nokey",)), "--set expects section.key=value"),
        (("dqn", "cpu", ("env.num_envs=6",)), "multiple or a divisor"),
        (("bsdqnadv", "cpu", ("train.adversary_eps_finish=90000",)),
         "'train.adversary_eps_finish' \\(90000\\) counts env steps from the adversary's first turn"),
        (("advscripted", "cpu", ("train.total_steps=150000",)), "at most train.total_steps - xi = 30000"),
        (("bsdqnadv", "cpu", ("train.adversary_eps_begin=50000",)), "must be > train.adversary_eps_begin"),
        (("bsdqn", "cpu", ("schedule.protagonist=scripted",)), "nothing learns"),
        (("bsdqn", "cpu", ("schedule.protagonist=human",)), "must be one of learned, scripted"),
        (("bsdqn", "cpu", ("train.frame_capacity=100",)), "'train.frame_capacity' \\(100\\) is too small"),
        (("bsdqn", "cpu", ("train.frame_capacity=-1",)), "'train.frame_capacity' must be >= 0"),
        (("bsdqn", "cpu", ("protagonist.adam_eps=0",)), "'protagonist.adam_eps' must be > 0"),
        (("bsdqn", "cpu", ("adversary.max_grad_norm=-1",)), "'adversary.max_grad_norm' must be >= 0"),
        (("bsdqn", "cpu", ("protagonist.layer_norm=yes please",)), "'protagonist.layer_norm' must be true/false"),
        (("bsdqn", "cpu", ("adversary.head_hidden=-1",)), "'adversary.head_hidden' must be >= 0"),
        (("bsdqn", "cpu", ("protagonist.dueling=maybe",)), "'protagonist.dueling' must be true/false"),
    ],
)
def test_bad_input_is_one_clear_line(args, match):
    with pytest.raises(ConfigError, match=match) as err:
        load_config(*args)
    assert "\n" not in str(err.value)


def test_saved_config_round_trips(tmp_path):
    c = load_config("bsdqnadvriskaverse", "cpu", ["protagonist.mlp_features=[32]"], seed=7)
    save_config(c, tmp_path / "config.yaml")
    assert load_saved_config(tmp_path / "config.yaml") == c
    assert dataclasses.asdict(c) == dataclasses.asdict(load_saved_config(tmp_path / "config.yaml"))


def test_exponent_floats_without_a_dot_are_numbers():
    # YAML 1.1 (PyYAML) reads 3e-4 as the string '3e-4'; the README's own example
    # --set protagonist.learning_rate=3e-4 must give the float.
    c = load_config("bsdqn", "smoke", ["train.total_steps=50000", "protagonist.learning_rate=3e-4",
                                       "adversary.mask_rate=+1E-2", "train.gamma=9.9e-1",
                                       "adversary.learning_rate=1.5e3"])
    assert c.protagonist.learning_rate == 3e-4 and isinstance(c.protagonist.learning_rate, float)
    assert c.adversary.mask_rate == 0.01 and c.train.gamma == 0.99 and c.adversary.learning_rate == 1500.0
    assert yaml.safe_load("3e-4") == "3e-4"  # the resolver is the project's own, not PyYAML's global one
    with pytest.raises(ConfigError, match="'train.batch_size' must be an integer, got 32.0"):
        load_config("bsdqn", "smoke", ["train.batch_size=3.2e1"])
    with pytest.raises(ConfigError, match="'protagonist.learning_rate' must be a number, got '3e-4x'"):
        load_config("bsdqn", "smoke", ["protagonist.learning_rate=3e-4x"])


def test_exponent_floats_in_yaml_files(tmp_path):
    path = tmp_path / "config.yaml"
    save_config(load_config("bsdqn", "smoke"), path)
    path.write_text(path.read_text().replace("learning_rate: 0.0001", "learning_rate: 3e-4", 1))
    assert "learning_rate: 3e-4" in path.read_text()
    c = load_saved_config(path)
    assert c.protagonist.learning_rate == 3e-4 and c.adversary.learning_rate == 1e-4

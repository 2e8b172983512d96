"""The project's XLA:CPU options apply to its own programs only (rararl_jax._xla)."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import jaxlib
import numpy as np
import pytest

import rararl_jax
from rararl_jax import _xla
from rararl_jax.agent import (
    EnsembleQNetwork, Transition, bootstrap_mask, init_agent, make_optimizer, masked_td_loss, update,
)


def _ynn_fusions(fn, *args) -> int:
    """Number of YNN fusions XLA made of ``fn``'s program."""
    return fn.lower(*args).compile().as_text().count('"kind":"__ynn_fusion"')


def test_import_leaves_user_programs_alone_and_jit_adds_the_options():
    # jaxlib 0.10.2's YNN dot path returns garbage for a dot whose right operand
    # is a broadcast scalar constant; importing rararl_jax must not turn it on
    # for a user's own jax.jit (it used to set XLA_FLAGS process-wide).
    a = np.random.default_rng(0).standard_normal((64, 48)).astype(np.float32)
    f = lambda a: jnp.dot(a, jnp.full((48, 32), 2.0))  # noqa: E731
    assert "ynn" not in os.environ.get("XLA_FLAGS", "")
    plain = jax.jit(f)
    np.testing.assert_allclose(np.asarray(plain(a)), a @ np.full((48, 32), 2.0, np.float32), rtol=1e-4, atol=1e-4)
    if jax.default_backend() == "cpu" and _xla.MEASURED.get(_xla.jaxlib_version()):
        assert rararl_jax.compiler_options() == {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_DOT"}
        # The option fuses a chain of dots into one YNN subgraph; by default each
        # dot is its own YNN fusion. So the option reaches rararl_jax.jit only.
        chain = lambda a, w: jnp.dot(jnp.dot(a, w), w.T)  # noqa: E731
        assert _ynn_fusions(jax.jit(chain), a, a.T[:, :32]) == 2
        assert _ynn_fusions(rararl_jax.jit(chain), a, a.T[:, :32]) == 1


def test_options_follow_the_jaxlib_version(monkeypatch):
    # An option XLA does not know is an error ("No such compile option"), and the
    # option's effect changes between releases: only measured jaxlibs get it.
    if jax.default_backend() != "cpu":
        return
    on = {"xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_DOT"}
    for version, want in (((0, 10), on), ((0, 9), {}), ((0, 11), {}), ((0, 13), {}), ((1, 0), {})):
        monkeypatch.setattr(_xla, "jaxlib_version", lambda v=version: v)
        assert rararl_jax.compiler_options() == (want if _xla.MEASURED.get(version) else {}), version
        assert (want == on) == bool(_xla.MEASURED.get(version)), version
    monkeypatch.undo()
    assert _xla.jaxlib_version() == tuple(int(p) for p in jaxlib.__version__.split(".")[:2])
    assert "jaxlib " + jaxlib.__version__ in _xla.describe()


def test_a_dot_by_a_broadcast_constant_is_right_with_the_options_of_newer_jaxlibs():
    # jaxlib 0.10.2's YNN dot path returns garbage for this with the option, so there the
    # project passes it per program only. Where a newer jaxlib gets the option, it must be right.
    a = np.random.default_rng(1).standard_normal((64, 48)).astype(np.float32)
    if _xla.jaxlib_version() <= (0, 10) or not rararl_jax.compiler_options():
        pytest.skip("the option is off here, or this is the jaxlib with the known miscompile")
    for fill in (0.0, 2.0):
        got = rararl_jax.jit(lambda a, fill=fill: jnp.dot(a, jnp.full((48, 32), fill)))(a)
        np.testing.assert_allclose(np.asarray(got), a @ np.full((48, 32), fill, np.float32), rtol=1e-4, atol=1e-4)


def test_options_can_be_switched_off_by_env():
    code = ("import rararl_jax; o = rararl_jax.compiler_options(); assert o == {}, o; "
            "import jax.numpy as jnp; rararl_jax.jit(lambda x: x + 1)(jnp.ones(2))")
    for extra in ({"RARARL_NO_XLA_FLAGS": "1"}, {"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=dot"}):
        subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, **extra})


@pytest.mark.slow
def test_pixel_and_state_updates_match_with_and_without_the_options():
    # The trainer's hot path compiled with the option gives what it gives without
    # (guards against the YNN miscompile reaching the project's own programs).
    key = jax.random.key(0)
    opt = make_optimizer(1e-3)
    cases = (
        (EnsembleQNetwork(3, 9, torso="nature"), jax.random.randint(key, (2, 4, 84, 84, 12), 0, 256).astype(jnp.uint8)),
        (EnsembleQNetwork(3, 9, torso="mlp"), jax.random.normal(key, (2, 4, 16))),
    )
    for net, obs in cases:
        agent = init_agent(jax.random.key(1), net, obs[0][:1], opt)
        batch = Transition(obs=obs[0], action=jnp.arange(4) % 9, ret=jnp.ones(4), discount=jnp.full(4, 0.99),
                           next_obs=obs[1], done=jnp.zeros(4, bool))

        mask = bootstrap_mask(jax.random.key(2), 4, 3, 1.0, 2)

        def step(agent, batch):  # gradients as well as the Adam step: Adam's first step keeps only their signs
            grads = jax.grad(lambda p: masked_td_loss(p, agent.target_params, net.apply, batch, mask)[0])(agent.params)
            new, info = update(agent, batch, mask, net.apply, opt)
            return grads, new.params, info["loss"]

        g_ynn, p_ynn, l_ynn = rararl_jax.jit(step)(agent, batch)
        g_ref, p_ref, l_ref = jax.jit(step)(agent, batch)
        assert np.isfinite(float(l_ynn))
        np.testing.assert_allclose(float(l_ynn), float(l_ref), rtol=1e-4)
        for a, b in zip(jax.tree.leaves(g_ynn), jax.tree.leaves(g_ref)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5 * float(np.abs(b).max()))
        for a, b in zip(jax.tree.leaves(p_ynn), jax.tree.leaves(p_ref)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-6)

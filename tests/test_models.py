"""The world model (activetouch/models.py): analytic and autodiff Jacobians, noise heads, params."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import models
from activetouch.config import ModelConfig

SMALL = dict(latent_dim=10, obs_dim=4, action_dim=3, hidden_dim=16, n_layers=3)


def _point(config, seed=1):
    dtype = jnp.dtype(config.dtype)
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    s = 0.7 * jax.random.normal(k1, (config.latent_dim,), dtype)
    a = jax.random.normal(k2, (config.action_dim,), dtype)
    m = jax.random.uniform(k3, (), dtype)
    return s, m, a


@jax.jit
def _perturbed(params, key, scale=0.3):
    """Params with random non-zero weights everywhere (the noise read-outs start at zero)."""
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.random.split(key, len(leaves))
    leaves = [x + scale * jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)]
    return jax.tree.unflatten(treedef, leaves)


@pytest.mark.parametrize("dtype, tol", [("float32", 1e-5), ("float64", 1e-12)])
def test_analytic_gru_jacobian_equals_jacfwd(dtype, tol):
    with jax.enable_x64(dtype == "float64"):
        config = ModelConfig(dtype=dtype, **SMALL)
        params = _perturbed(models.init_params(jax.random.key(0), config), jax.random.key(5))
        jac_s, jac_m = jax.jit(jax.jacfwd(models.dynamics, 1)), jax.jit(jax.jacfwd(models.dynamics, 2))
        dyn_jac = jax.jit(models.dynamics_jacobian)
        for seed in range(2):
            s, m, a = _point(config, seed)
            s_next, f_s, f_m = dyn_jac(params, s, m, a)
            np.testing.assert_allclose(s_next, jax.jit(models.dynamics)(params, s, m, a), rtol=tol, atol=tol)
            np.testing.assert_allclose(f_s, jac_s(params, s, m, a), atol=tol)
            np.testing.assert_allclose(f_m, jac_m(params, s, m, a), atol=tol)


@pytest.mark.fast
def test_factored_gru_jacobian_applies_like_the_dense_one():
    """GRUStateJacobian.apply / transpose_apply (shared kernels, per-state diagonals) equal products
    with the autodiff Jacobian, for vectors and blocks of columns; dense_transposed is its F^T."""
    with jax.enable_x64(True):
        config = ModelConfig(dtype="float64", **SMALL)
        params = _perturbed(models.init_params(jax.random.key(0), config), jax.random.key(7))
        s, m, a = _point(config)
        s_next, f_op, f_m, q_std = params.linearise_dynamics_factored(s, m, a)
        f_s = jax.jacfwd(models.dynamics, 1)(params, s, m, a)
        np.testing.assert_allclose(s_next, models.dynamics(params, s, m, a), atol=1e-12)
        np.testing.assert_allclose(f_m, jax.jacfwd(models.dynamics, 2)(params, s, m, a), atol=1e-12)
        np.testing.assert_allclose(q_std, models.process_std(params, s, m, a), atol=1e-12)
        np.testing.assert_allclose(f_op.dense_transposed(), f_s.T, atol=1e-12)
        block = jax.random.normal(jax.random.key(8), (config.latent_dim, 5), jnp.float64)
        for v in (block, block[:, 0]):
            np.testing.assert_allclose(f_op.apply(v), f_s @ v, atol=1e-12)
            np.testing.assert_allclose(f_op.transpose_apply(v), f_s.T @ v, atol=1e-12)


@pytest.mark.fast
def test_jacobians_equal_finite_differences():
    with jax.enable_x64(True):
        config = ModelConfig(dtype="float64", **SMALL)
        params = _perturbed(models.init_params(jax.random.key(0), config), jax.random.key(6))
        s, m, a = _point(config)
        eps = 1e-6
        basis = np.eye(config.latent_dim)
        dyn, obs = jax.jit(models.dynamics), jax.jit(models.observe)
        fd_s = np.stack([(dyn(params, s + eps * e, m, a) - dyn(params, s - eps * e, m, a)) / (2 * eps) for e in basis], axis=1)
        fd_m = (dyn(params, s, m + eps, a) - dyn(params, s, m - eps, a)) / (2 * eps)
        fd_h = np.stack([(obs(params, s + eps * e) - obs(params, s - eps * e)) / (2 * eps) for e in basis], axis=1)
        _, f_s, f_m = jax.jit(models.dynamics_jacobian)(params, s, m, a)
        o, h = jax.jit(models.observe_jacobian)(params, s)
        np.testing.assert_allclose(f_s, fd_s, atol=1e-7)
        np.testing.assert_allclose(f_m, fd_m, atol=1e-7)
        np.testing.assert_allclose(h, fd_h, atol=1e-7)
        np.testing.assert_allclose(o, models.observe(params, s), atol=1e-12)
        assert np.max(np.abs(f_s)) > 1e-2 and np.max(np.abs(h)) > 1e-2  # not trivially zero


@pytest.mark.fast
def test_noise_heads_positive_with_floor_and_initial_values():
    config = ModelConfig(std_floor=0.01, init_process_std=0.05, init_obs_std=0.5, **SMALL)
    params = models.init_params(jax.random.key(0), config)
    s, m, a = _point(config)
    np.testing.assert_allclose(models.process_std(params, s, m, a), 0.05, rtol=1e-5)
    np.testing.assert_allclose(models.obs_std(params, s), 0.5, rtol=1e-5)
    # Far-out weights drive the raw output to -inf: the std stays at (not below) the floor.
    params = jax.tree.map(lambda x: x - 100.0, params)
    q = models.process_std(params, 10 * s, m, a)
    r = models.obs_std(params, 10 * s)
    assert q.shape == (config.latent_dim,) and r.shape == (config.obs_dim,)
    assert np.all(np.asarray(q) >= 0.01) and np.all(np.asarray(r) >= 0.01)
    # obs_std_floor: its own floor for Gamma only
    config = ModelConfig(std_floor=0.01, obs_std_floor=0.2, init_process_std=0.05, init_obs_std=0.5, **SMALL)
    params = jax.tree.map(lambda x: x - 100.0, models.init_params(jax.random.key(0), config))
    np.testing.assert_allclose(models.obs_std(params, 10 * s), 0.2, rtol=1e-5)
    assert float(jnp.min(models.process_std(params, 10 * s, m, a))) < 0.2
    with pytest.raises(ValueError, match="init_obs_std"):
        ModelConfig(obs_std_floor=0.6, init_obs_std=0.5, **SMALL)


@pytest.mark.fast
def test_params_is_a_pytree_with_static_config():
    config = ModelConfig(**SMALL)
    params = models.init_params(jax.random.key(0), config)
    leaves = jax.tree.leaves(params)
    assert leaves and all(isinstance(x, jax.Array) and x.dtype == jnp.float32 for x in leaves)
    doubled = jax.tree.map(lambda x: 2 * x, params)
    assert doubled.config == config and doubled.graphdef == params.graphdef
    s, m, a = _point(config)
    out = jax.jit(models.dynamics)(params, s, m, a)
    batched = jax.vmap(models.dynamics, in_axes=(None, 0, 0, 0))(params, s[None], m[None], a[None])
    np.testing.assert_allclose(batched[0], out, rtol=1e-6, atol=1e-6)


def test_paper_default_sizes():
    config = ModelConfig()
    params = models.init_params(jax.random.key(0), config)
    s, m, a = _point(config)
    s_next, f_s, f_m, q = params.linearise_dynamics(s, m, a)
    o, h, r = params.linearise_observation(s)
    assert s_next.shape == (128,) and f_s.shape == (128, 128) and f_m.shape == (128,) and q.shape == (128,)
    assert o.shape == (13,) and h.shape == (13, 128) and r.shape == (13,)
    module = params.module()
    assert len(module.observation.blocks) + 1 == 5 and module.observation.inp.kernel.shape == (128, 128)


def test_float64_without_x64_raises():
    with pytest.raises(ValueError, match="float64"):
        models.init_params(jax.random.key(0), ModelConfig(dtype="float64", **SMALL))


def test_zero_property_input_makes_the_untrained_filter_claim_no_information():
    """ModelConfig.zero_property_input: df/dm = 0 at init, so the filter's property sigma follows
    the prior plus its random walk whatever it observes; with the default init it shrinks; the
    loss still reaches the zeroed weights."""
    from activetouch import filter as F
    from activetouch import losses
    from activetouch.data import Batch

    small = dict(latent_dim=6, obs_dim=3, action_dim=2, hidden_dim=16, n_layers=2)
    obs = jax.random.normal(jax.random.key(1), (20, 3))
    actions = jax.random.normal(jax.random.key(2), (20, 2))
    sigmas = {}
    for zero in (False, True):
        params = models.init_params(jax.random.key(0), ModelConfig(**small, zero_property_input=zero))
        _, filtered = F.filter_sequence_with_predictions(params, F.initial_belief(params), actions, obs)
        sigmas[zero] = float(jnp.sqrt(filtered.cov[-1, -1, -1]))
    prior = (0.3 ** 2 + 20 * 1e-3 ** 2) ** 0.5
    np.testing.assert_allclose(sigmas[True], prior, rtol=1e-4)
    assert sigmas[False] < 0.9 * prior, sigmas
    params = models.init_params(jax.random.key(0), ModelConfig(**small, zero_property_input=True))
    b0 = F.initial_belief(params)
    batch = Batch(obs=obs[None], actions=actions[None], property=jnp.array([0.7]),
                  belief0=jax.tree.map(lambda x: x[None], b0))
    grads = jax.grad(losses.loss)(params, batch, jax.random.key(3))
    assert float(jnp.max(jnp.abs(grads.state["dynamics"]["input_gates"]["kernel"][...][0]))) > 0


@pytest.mark.fast
def test_action_scale_divides_the_action_the_dynamics_and_process_noise_see():
    """ModelConfig.action_scale c: f, Sigma and the Jacobians (plain and transposed) of a model
    with scale c at action a equal the same weights' with scale 1 at a / c, the property
    Jacobian F_m included."""
    plain = _perturbed(models.init_params(jax.random.key(0), ModelConfig(**SMALL)), jax.random.key(2))
    scaled = dataclasses.replace(plain, config=plain.config.replace(action_scale=0.05))
    s, m, a = _point(plain.config)
    for got, want in ((scaled.linearise_dynamics(s, m, a), plain.linearise_dynamics(s, m, a / 0.05)),
                      (scaled.linearise_dynamics_transposed(s, m, a), plain.linearise_dynamics_transposed(s, m, a / 0.05)),
                      (scaled.transition(s, m, a), plain.transition(s, m, a / 0.05))):
        jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6), got, want)
    assert not np.allclose(models.dynamics(scaled, s, m, a), models.dynamics(plain, s, m, a))
    with pytest.raises(ValueError, match="action_scale"):
        ModelConfig(**SMALL, action_scale=0.0)


@pytest.mark.fast
def test_property_gate_cuts_the_property_out_of_the_dynamics_without_predicted_force():
    """ModelConfig.property_gate_force_n F: where the wrist force h(s) predicts changes by >= F
    the model is the ungated one; below F it is the ungated one at m = 0, with F_m = 0 in every
    linearisation, so the filter's property sigma follows the prior and its random walk alone."""
    from activetouch import filter as F
    from activetouch.features import force_change_n

    sizes = dict(SMALL, obs_dim=13)
    plain = _perturbed(models.init_params(jax.random.key(0), ModelConfig(**sizes)), jax.random.key(2))
    s, m, a = _point(plain.config)
    predicted = float(force_change_n(models.observe(plain, s)))
    touching = dataclasses.replace(plain, config=plain.config.replace(property_gate_force_n=0.5 * predicted))
    free = dataclasses.replace(plain, config=plain.config.replace(property_gate_force_n=2.0 * predicted))
    assert float(models.property_gate(touching, s)) == 1.0 and float(models.property_gate(free, s)) == 0.0
    for gated, m_seen in ((touching, m), (free, jnp.zeros_like(m))):
        for method in ("linearise_dynamics", "linearise_dynamics_transposed", "transition"):
            got, want = getattr(gated, method)(s, m, a), getattr(plain, method)(s, m_seen, a)
            if method != "transition":  # F_m: the ungated one where touching, zero where free
                want = (*want[:2], want[2] if gated is touching else jnp.zeros_like(want[2]), want[3])
            jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6), got, want)
        np.testing.assert_allclose(gated.linearise_dynamics_factored(s, m, a)[2], gated.linearise_dynamics(s, m, a)[2],
                                   rtol=1e-5, atol=1e-6)
    assert float(jnp.max(jnp.abs(plain.linearise_dynamics(s, m, a)[2]))) > 0
    # A filter that never predicts force (F huge) draws no property information from any reading.
    never = dataclasses.replace(plain, config=plain.config.replace(property_gate_force_n=1e9))
    obs = jax.random.normal(jax.random.key(1), (20, 13))
    actions = jax.random.normal(jax.random.key(2), (20, 3))
    _, filtered = F.filter_sequence_with_predictions(never, F.initial_belief(never), actions, obs)
    np.testing.assert_allclose(float(jnp.sqrt(filtered.cov[-1, -1, -1])), (0.3 ** 2 + 20 * 1e-3 ** 2) ** 0.5, rtol=1e-4)
    for bad in (0.0, -1.0, True, "0.5"):
        with pytest.raises(ValueError, match="property_gate_force_n"):
            ModelConfig(**sizes, property_gate_force_n=bad)
    with pytest.raises(ValueError, match="obs_dim"):
        ModelConfig(**SMALL, property_gate_force_n=0.5)

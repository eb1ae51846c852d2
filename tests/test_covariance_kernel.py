"""Tests of the Pallas covariance kernel (activetouch/covariance_kernel.py) and of the rollout's
explicit_covariance="pallas*" paths. The kernel runs in the Pallas interpreter here (no GPU); a
lowering test checks that it also lowers to a Triton module for a CUDA GPU."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from activetouch import covariance_kernel as ck
from activetouch import filter as ekf
from activetouch import models
from activetouch.belief_rollout import belief_log_sigmas, belief_log_sigmas_reference, sample_rollout_noise
from activetouch.config import ModelConfig
from activetouch.contact_zone import ContactZoneModel
from activetouch.mpc import PlanConfig, plan

SMALL = ModelConfig(latent_dim=16, obs_dim=5, action_dim=3, hidden_dim=16, n_layers=3)


def _inputs(n, d, k, seed=0):
    """Random kernel inputs for k candidates: a SPD previous covariance, a downdate factor, etc."""
    rng = np.random.default_rng(seed)

    def r(*shape):
        return jnp.asarray(rng.standard_normal(shape), jnp.float32)

    a = r(k, n, n)
    f_m, fp, p_mm = r(k, n), r(k, n), r(k, 1) ** 2
    return dict(p_prev=jnp.einsum("kij,klj->kil", a, a) / n + jnp.eye(n)[None], w=0.1 * r(k, d, n),
                kernel=r(n, 3 * n) / np.sqrt(n), z=r(k, n), scale=r(k, 3 * n), f_m=f_m, fp=fp,
                c=fp + f_m * p_mm, q_var=r(k, n) ** 2, h=r(k, d, n))


def _xla_step(kernel, p_prev, w, z, scale, f_m, fp, c, q_var, h):
    """The same step written with dense matrices (as belief_rollout's XLA path)."""
    n = z.shape[0]
    ft = models.GRUStateJacobian(kernel, z, scale).dense_transposed()
    p = p_prev - w.T @ w
    out = ft.T @ (p @ ft) + jnp.outer(f_m, fp) + jnp.outer(c, f_m) + jnp.diag(q_var)
    return out, out @ h.T


def _kernel_step(kernel, p_prev, w, z, scale, f_m, fp, c, q_var, h, interpret=True):
    dp = ck.padded_size(h.shape[0])
    return ck.covariance_step(p_prev, ck.pad_rows(w, dp), kernel, z, scale, f_m, fp, c, q_var,
                              ck.pad_rows(h, dp).T, interpret=interpret)


@pytest.mark.parametrize("n,d", [(16, 5), (128, 13)])
def test_kernel_equals_dense_step(n, d):
    """P' and U from the kernel (interpreted, vmapped over 3 candidates) equal the dense formulas;
    U's padding columns are exactly zero."""
    x = _inputs(n, d, 3)
    args = (x["p_prev"], x["w"], x["z"], x["scale"], x["f_m"], x["fp"], x["c"], x["q_var"], x["h"])
    with jax.default_matmul_precision("highest"):
        ref_p, ref_u = jax.vmap(lambda *a: _xla_step(x["kernel"], *a))(*args)
        got_p, got_u = jax.vmap(lambda *a: _kernel_step(x["kernel"], *a))(*args)
    assert got_p.shape == (3, n, n) and got_u.shape == (3, n, ck.padded_size(d))
    scale = float(jnp.abs(ref_p).max())
    np.testing.assert_allclose(got_p, ref_p, atol=1e-5 * scale)
    np.testing.assert_allclose(got_u[..., :d], ref_u, atol=1e-5 * float(jnp.abs(ref_u).max()))
    assert float(jnp.abs(got_u[..., d:]).max()) == 0.0
    assert float(jnp.abs(got_p - got_p.transpose(0, 2, 1)).max()) < 1e-4 * scale  # symmetric, as it must be


def test_pallas_steps_carry_the_filters_belief():
    """Three explicit steps with the kernel (interpreted) carry exactly the filter's belief: the
    carried predicted covariance minus its pending downdate W^T W equals filter.update's
    covariance, blocks p, q and the mean too. Strongly observed (obs std 0.05, prior std ~1), so
    that the downdate is large (checked) and skipping it anywhere would fail."""
    from activetouch import belief_rollout as br

    config = SMALL.replace(init_obs_std=0.05)
    params = models.init_params(jax.random.key(3), config)
    n, n1 = config.latent_dim, config.state_dim
    k1, k2, k3, k4 = jax.random.split(jax.random.key(4), 4)
    a = jax.random.normal(k1, (n1, n1)) / np.sqrt(n1)
    belief = ekf.Belief(mean=0.3 * jax.random.normal(k2, (n1,)), cov=a @ a.T + 0.1 * jnp.eye(n1))
    actions = 0.05 * jax.random.normal(k3, (3, 3))
    noise = sample_rollout_noise(k4, 3, n1, config.obs_dim, jnp.float32)
    cov = belief.cov
    carry = br._Carry(mu_s=belief.mean[:n], mu_m=belief.mean[n], p_ss=cov[:n, :n], p_sm=cov[:n, n], p_mm=cov[n, n],
                      x_s=belief.mean[:n], x_m=belief.mean[n], w_down=jnp.zeros((ck.padded_size(config.obs_dim), n)))
    x_s, x_m, ref = carry.x_s, carry.x_m, belief
    for t in range(3):
        inputs = (actions[t], noise.process[t], noise.obs[t])
        carry, _ = br._full_step_pallas(params, config.property_eps, config.cov_jitter, carry, inputs, "unrolled", True)
        x_s, x_m, obs = br._world_step(params, config.property_eps, x_s, x_m, *inputs)
        ref = ekf.update(params, ekf.predict(params, ref, actions[t]), obs)
    downdate = carry.w_down.T @ carry.w_down
    assert float(jnp.abs(downdate).max()) > 0.05 * float(jnp.abs(carry.p_ss).max())  # the downdate matters
    tol = dict(rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(carry.p_ss - downdate, ref.cov[:n, :n], **tol)
    np.testing.assert_allclose(carry.p_sm, ref.cov[:n, n], **tol)
    np.testing.assert_allclose(carry.p_mm, ref.cov[n, n], **tol)
    np.testing.assert_allclose(jnp.append(carry.mu_s, carry.mu_m), ref.mean, **tol)


@pytest.mark.parametrize("horizon,implicit_steps", [(4, 1), (5, 2)])
def test_pallas_rollout_equals_filter_predict_update(horizon, implicit_steps):
    """The rollout with the kernel (interpreted) for its explicit steps equals activetouch.filter's
    predict/update, including the implicit tail built on the deferred downdate (strongly observed,
    as above, so that the downdate moves log sigma)."""
    params = models.init_params(jax.random.key(0), SMALL.replace(init_obs_std=0.05))
    n1 = SMALL.state_dim
    k1, k2, k3, k4 = jax.random.split(jax.random.key(1), 4)
    a = 0.1 * jax.random.normal(k1, (n1, n1))
    belief = ekf.Belief(mean=0.3 * jax.random.normal(k2, (n1,)), cov=a @ a.T / n1 + 1e-3 * jnp.eye(n1))
    x0 = belief.mean + 0.1 * jax.random.normal(k3, (n1,))
    candidates = 0.05 * jax.random.normal(k4, (3, horizon, 3))
    noise = sample_rollout_noise(jax.random.key(5), horizon, n1, SMALL.obs_dim, jnp.float32)
    belief = belief._replace(cov=10.0 * belief.cov)

    def run(explicit):
        one = lambda seq: belief_log_sigmas(params, belief, x0, seq, noise, implicit_steps=implicit_steps,  # noqa: E731
                                            explicit_covariance=explicit)
        return jax.jit(jax.vmap(one))(candidates)

    ref = jax.vmap(lambda seq: belief_log_sigmas_reference(params, belief, x0, seq, noise))(candidates)
    got = run("pallas_interpret")
    assert np.all(np.isfinite(got)) and np.ptp(np.asarray(ref)) > 1e-3  # not comparing constants
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got, run("xla"), rtol=1e-5, atol=1e-5)


def test_bad_explicit_covariance_fails_before_tracing():
    params = models.init_params(jax.random.key(0), SMALL)
    with pytest.raises(ValueError, match="explicit_covariance must be one of"):
        PlanConfig(explicit_covariance="cuda")
    belief = ekf.initial_belief(params)
    noise = sample_rollout_noise(jax.random.key(0), 2, SMALL.state_dim, SMALL.obs_dim, jnp.float32)
    x0, actions = belief.mean, jnp.zeros((2, 3))
    if jax.default_backend() != "gpu":
        with pytest.raises(ValueError, match="Triton kernel for a GPU"):
            belief_log_sigmas(params, belief, x0, actions, noise, explicit_covariance="pallas")
    odd = models.init_params(jax.random.key(0), SMALL.replace(latent_dim=24))
    with pytest.raises(ValueError, match="power of two"):
        belief_log_sigmas(odd, ekf.initial_belief(odd), ekf.initial_belief(odd).mean, actions,
                          sample_rollout_noise(jax.random.key(0), 2, 25, SMALL.obs_dim, jnp.float32),
                          explicit_covariance="pallas_interpret")
    for n, d, dtype, what in [(256, 13, jnp.float32, "power of two in"), (16, 32, jnp.float32, "obs_dim <= latent_dim"),
                              (128, 16, "float64", "needs float32")]:
        with pytest.raises(ValueError, match=what):
            ck.check_sizes(n, d, dtype)
    with pytest.raises(ValueError, match="needs rollout='fused'"):
        PlanConfig(rollout="reference", explicit_covariance="pallas_interpret")
    # all steps implicit: the kernel never runs, so the odd latent size is accepted
    belief_log_sigmas(odd, ekf.initial_belief(odd), ekf.initial_belief(odd).mean, actions,
                      sample_rollout_noise(jax.random.key(0), 2, 25, SMALL.obs_dim, jnp.float32),
                      implicit_steps=2, explicit_covariance="pallas_interpret")
    zone = ContactZoneModel()
    with pytest.raises(ValueError, match="learned GRU"):
        plan(zone, ekf.Belief(mean=jnp.zeros(5), cov=jnp.eye(5)), jax.random.key(0),
             PlanConfig(num_candidates=4, horizon=2, implicit_steps=1, explicit_covariance="pallas_interpret"))


def test_kernel_lowers_to_a_triton_module_for_cuda():
    """jax.export lowers the vmapped kernel for a CUDA H100 on this CPU-only machine: every op in
    the kernel has a Triton lowering and the block shapes are legal (compiling the module to PTX
    still needs the GPU). Uses jax's private GPU-info hook to name the card."""
    registration = pytest.importorskip("jax._src.pallas.triton.pallas_call_registration")
    gpu_info = registration.gpu_info_lib  # jax._src.gpu_info in 0.12, jax._src.pallas.triton.gpu_info in 0.11
    x = _inputs(128, 13, 2)
    args = (x["p_prev"], x["w"], x["z"], x["scale"], x["f_m"], x["fp"], x["c"], x["q_var"], x["h"])
    f = jax.jit(jax.vmap(lambda *a: _kernel_step(x["kernel"], *a, interpret=False)))
    original = gpu_info.get_gpu_info
    gpu_info.get_gpu_info = lambda: gpu_info.get_gpu_info_from_version(gpu_info.GpuVersion.H100)
    try:
        exported = jax.export.export(f, platforms=["cuda"], disabled_checks=[
            jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(*args)
    finally:
        gpu_info.get_gpu_info = original
    text = exported.mlir_module()
    assert "__gpu$xla.gpu.triton" in text and "ekf_covariance_step" in text

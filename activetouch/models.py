"""The learned world model of the paper (section 3.1): GRU dynamics f, observation MLP h and the
diagonal-Cholesky noise nets Sigma (process) and Gamma (observation), as Flax NNX modules.

The modules are split once into (graphdef, state) and carried as `Params`, a pytree whose leaves
are the weights and whose static fields are the graphdef and the `ModelConfig`; every function
here is pure and needs only `params`. The property `m` enters in normalised units ([0, 1] over
the configured range).

The GRU cell is written out (gates from two `nnx.Linear` maps, "reset after" form as in cuDNN):

    z = sigmoid(Wx_z x + Uh_z h)         x = [g m, a]   (g = property_gate: 1 unless gated)
    r = sigmoid(Wx_r x + Uh_r h)
    u = Uh_c h                           (Uh_* include their biases)
    c = tanh(Wx_c x + r * u)
    h' = (1 - z) * c + z * h

so that its Jacobian is analytic and cheap: dh'/dh is diag(z) plus row-scaled copies of the three
hidden weight matrices (O(n^2) elementwise work, no matmul); see `dynamics_jacobian`. The planner
can also apply it without forming it (`GRUStateJacobian`: the kernels are shared by all states).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx, struct

from activetouch.config import ModelConfig
from activetouch.features import is_free_space


def _inverse_softplus(y: float) -> float:
    return y + math.log(-math.expm1(-y))


def _std_head(raw: jax.Array, init_std: float, floor: float) -> jax.Array:
    """Positive std with a floor; equals init_std where raw == 0."""
    return floor + jax.nn.softplus(raw + _inverse_softplus(init_std - floor))


class GRUStateJacobian(NamedTuple):
    """F = dh'/dh of one GRU step, factored: F^T = diag(diag) + sum_g kernel_g diag(scale_g) over
    the gate blocks g = z, r, c, with kernel f32[n, 3n] (the hidden kernel as stored, [in, out];
    shared by every state and candidate) and diag f32[n], scale f32[3n] (per state). Applying it
    costs 6 n^2 flops per column and reads no per-state n x n array."""

    kernel: jax.Array
    diag: jax.Array
    scale: jax.Array

    def transpose_apply(self, v: jax.Array) -> jax.Array:
        """F^T v for v f32[n] or f32[n, k]."""
        col = (slice(None),) + (None,) * (v.ndim - 1)
        stacked = jnp.concatenate([v, v, v]) * self.scale[col]
        return self.diag[col] * v + self.kernel @ stacked

    def apply(self, y: jax.Array) -> jax.Array:
        """F y for y f32[n] or f32[n, k]."""
        n = self.diag.shape[0]
        col = (slice(None),) + (None,) * (y.ndim - 1)
        gates = (self.kernel.T @ y) * self.scale[col]  # [3n(, k)]
        return self.diag[col] * y + gates[:n] + gates[n : 2 * n] + gates[2 * n :]

    def dense_transposed(self) -> jax.Array:
        """F^T f32[n, n] (column scalings of the stored kernel blocks, one contiguous pass)."""
        n = self.diag.shape[0]
        hidden = self.kernel * self.scale[None, :]
        return jnp.diag(self.diag) + hidden[:, :n] + hidden[:, n : 2 * n] + hidden[:, 2 * n :]


class GRUCell(nnx.Module):
    """Explicit GRU cell; input x = [m, a] (property first), hidden state h: f32[n]."""

    def __init__(self, input_dim: int, hidden_dim: int, *, rngs: nnx.Rngs, param_dtype=jnp.float32):
        self.hidden_dim = hidden_dim
        self.input_gates = nnx.Linear(input_dim, 3 * hidden_dim, rngs=rngs, param_dtype=param_dtype)
        self.hidden_gates = nnx.Linear(
            hidden_dim,
            3 * hidden_dim,
            rngs=rngs,
            param_dtype=param_dtype,
            kernel_init=nnx.initializers.orthogonal(),
        )

    def gates(self, h: jax.Array, x: jax.Array):
        """Returns (z, r, u, c), each f32[n]."""
        n = self.hidden_dim
        gx = self.input_gates(x)
        gh = self.hidden_gates(h)
        z = jax.nn.sigmoid(gx[:n] + gh[:n])
        r = jax.nn.sigmoid(gx[n : 2 * n] + gh[n : 2 * n])
        u = gh[2 * n :]
        c = jnp.tanh(gx[2 * n :] + r * u)
        return z, r, u, c

    def __call__(self, h: jax.Array, x: jax.Array) -> jax.Array:
        z, _, _, c = self.gates(h, x)
        return (1.0 - z) * c + z * h

    def jacobian_factored(self, h: jax.Array, x: jax.Array):
        """(h' f32[n], F: GRUStateJacobian (dh'/dh without forming it), (dh'/dx)^T f32[X, n]).

        dh'/dh^T = diag(z) + sum over the z, r, c blocks of (hidden kernel block) diag(scale_block):
        the kernels are shared by every state; only z and the scales (4 n numbers) depend on h, x.
        """
        z, r, u, c = self.gates(h, x)
        h_next = (1.0 - z) * c + z * h
        dz = z * (1.0 - z)  # sigmoid'
        dr = r * (1.0 - r)
        dc = (1.0 - c * c) * (1.0 - z)  # tanh' times the weight of c in h'
        # d h'/d gate for the z, r and candidate pre-activations, each f32[n]
        scale = jnp.concatenate([(h - c) * dz, dc * u * dr, dc * r])
        scale_x = jnp.concatenate([(h - c) * dz, dc * u * dr, dc])
        n = self.hidden_dim
        inputs = self.input_gates.kernel[...] * scale_x[None, :]
        f_x_t = inputs[:, :n] + inputs[:, n : 2 * n] + inputs[:, 2 * n :]
        return h_next, GRUStateJacobian(self.hidden_gates.kernel[...], z, scale), f_x_t

    def jacobian_transposed(self, h: jax.Array, x: jax.Array):
        """(h' f32[n], (dh'/dh)^T f32[n, n], (dh'/dx)^T f32[X, n]), analytically.

        Built TRANSPOSED because the kernels are stored [in, out] (d gate_i / d h_j = kernel[j, i]):
        the transpose is diag(z) plus COLUMN scalings of the kernels as stored, one contiguous
        pass (measured ~7x faster than forming dh'/dh at K = 256 candidates on a 2-core CPU).
        """
        h_next, f_h, f_x_t = self.jacobian_factored(h, x)
        return h_next, f_h.dense_transposed(), f_x_t


class ResidualMLP(nnx.Module):
    """n_layers hidden layers of width `hidden`: a projection then (n_layers - 1) residual layers
    x <- x + silu(W x + b), and a linear read-out (zero-initialised when `zero_out`)."""

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        hidden: int,
        n_layers: int,
        *,
        rngs: nnx.Rngs,
        zero_out: bool = False,
        param_dtype=jnp.float32,
    ):
        self.inp = nnx.Linear(in_dim, hidden, rngs=rngs, param_dtype=param_dtype)
        self.blocks = nnx.List(
            [
                nnx.Linear(
                    hidden,
                    hidden,
                    rngs=rngs,
                    param_dtype=param_dtype,
                    kernel_init=nnx.initializers.variance_scaling(0.5, "fan_in", "truncated_normal"),
                )
                for _ in range(n_layers - 1)
            ]
        )
        out_init = nnx.initializers.zeros_init() if zero_out else nnx.initializers.lecun_normal()
        self.out = nnx.Linear(hidden, out_dim, rngs=rngs, param_dtype=param_dtype, kernel_init=out_init)

    def __call__(self, x: jax.Array) -> jax.Array:
        y = jax.nn.silu(self.inp(x))
        for block in self.blocks:
            y = y + jax.nn.silu(block(y))
        return self.out(y)


class WorldModel(nnx.Module):
    """f (GRU), Sigma (process std), h (observation mean), Gamma (observation std)."""

    def __init__(self, config: ModelConfig, *, rngs: nnx.Rngs):
        c = config
        dt = jnp.dtype(c.dtype)
        n, d, a = c.latent_dim, c.obs_dim, c.action_dim
        self.dynamics = GRUCell(1 + a, n, rngs=rngs, param_dtype=dt)
        self.process_noise = ResidualMLP(
            n + 1 + a, n, c.hidden_dim, c.n_layers, rngs=rngs, zero_out=True, param_dtype=dt
        )
        self.observation = ResidualMLP(n, d, c.hidden_dim, c.n_layers, rngs=rngs, param_dtype=dt)
        self.obs_noise = ResidualMLP(
            n, d, c.hidden_dim, c.n_layers, rngs=rngs, zero_out=True, param_dtype=dt
        )


@struct.dataclass
class Params:
    """All learned weights (`state`, an nnx.State pytree) plus static graphdef and config."""

    state: nnx.State
    graphdef: nnx.GraphDef = struct.field(pytree_node=False)
    config: ModelConfig = struct.field(pytree_node=False)

    def module(self) -> WorldModel:
        return nnx.merge(self.graphdef, self.state)

    # The methods below are the interface the filters (activetouch/filter.py) uses; any model
    # providing them (e.g. the exact systems of activetouch/synthetic.py) can be filtered.
    def linearise_dynamics(self, s, m, a):
        """(s_next f32[n], F_s f32[n,n], F_m f32[n], process_std f32[n])."""
        s_next, f_s_t, f_m, q_std = self.linearise_dynamics_transposed(s, m, a)
        return s_next, f_s_t.T, f_m, q_std

    def linearise_dynamics_transposed(self, s, m, a):
        """Like linearise_dynamics with F_s TRANSPOSED (the planner's hot loop, no transpose)."""
        return _linearised(self, s, m, a, self.module().dynamics.jacobian_transposed)

    def linearise_dynamics_factored(self, s, m, a):
        """Like linearise_dynamics with F_s as a `GRUStateJacobian` (applied, never formed)."""
        return _linearised(self, s, m, a, self.module().dynamics.jacobian_factored)

    def linearise_observation(self, s):
        """(o f32[D], H f32[D,n], obs_std f32[D])."""
        o, h = observe_jacobian(self, s)
        return o, h, obs_std(self, s)

    # Jacobian-free evaluations, used by the unscented filter (activetouch/ukf.py).
    def transition(self, s, m, a):
        """(s_next f32[n], process_std f32[n])."""
        x, _ = _gru_input(self, s, m, a)
        return self.module().dynamics(s, x), _process_std_of_input(self, s, x)

    def emission(self, s):
        """(o f32[D], obs_std f32[D])."""
        return observe(self, s), obs_std(self, s)


def init_params(key: jax.Array, config: ModelConfig = ModelConfig()) -> Params:
    """Fresh parameters. `key`: a jax PRNG key. float64 configs need jax x64 enabled."""
    if not isinstance(config, ModelConfig):
        raise TypeError(f"config must be a ModelConfig, got {type(config).__name__}")
    if config.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("ModelConfig.dtype='float64' needs jax x64 (jax.experimental.enable_x64())")
    model = WorldModel(config, rngs=nnx.Rngs(params=key))
    if config.zero_property_input:  # row 0 of the input kernel multiplies m (_gru_input)
        kernel = model.dynamics.input_gates.kernel
        kernel[...] = kernel[...].at[0].set(0.0)
    graphdef, state = nnx.split(model)
    return Params(state=state, graphdef=graphdef, config=config)


def property_gate(params: Params, s: jax.Array) -> jax.Array:
    """f32[]: 1 where the property acts on the dynamics and process noise. Always 1 with
    ModelConfig.property_gate_force_n None; else 1 while the wrist force that h(s) predicts at the
    latent s (the EKF's mean, a UKF sigma point, a simulated state in the planner) differs from
    its reading at reset by at least that many newtons, 0 below, held constant under
    differentiation (the EKF linearises with the gate as it is at the mean)."""
    threshold = params.config.property_gate_force_n
    if threshold is None:
        return jnp.ones((), s.dtype)
    touching = ~is_free_space(observe(params, s), threshold)
    return jax.lax.stop_gradient(touching.astype(s.dtype))


def _gru_input(params: Params, s: jax.Array, m: jax.Array, a: jax.Array):
    """The dynamics' input [gate m, a / action_scale] f32[1 + A] and the gate f32[] (property_gate)."""
    gate = property_gate(params, s)
    return jnp.concatenate([jnp.reshape(gate * m, (1,)), a / params.config.action_scale]), gate


def dynamics(params: Params, s: jax.Array, m: jax.Array, a: jax.Array) -> jax.Array:
    """f(s, m, a): s f32[n], m f32[] (normalised), a f32[A] -> s_next f32[n]."""
    x, _ = _gru_input(params, s, m, a)
    return params.module().dynamics(s, x)


def dynamics_jacobian(params: Params, s: jax.Array, m: jax.Array, a: jax.Array):
    """Analytic (s_next f32[n], F_s = df/ds f32[n, n], F_m = df/dm f32[n])."""
    s_next, f_s, f_m, _ = params.linearise_dynamics(s, m, a)
    return s_next, f_s, f_m


def _linearised(params: Params, s, m, a, jacobian):
    """(s_next f32[n], F_s in the form `jacobian` builds, F_m f32[n], process_std f32[n]), the
    dynamics' input computed once: `jacobian(s, x)` is a GRUCell method returning
    (h', F_s, (dh'/dx)^T f32[1 + A, n]); F_m is its property row times the gate."""
    x, gate = _gru_input(params, s, m, a)
    s_next, f_s, f_x_t = jacobian(s, x)
    return s_next, f_s, gate * f_x_t[0], _process_std_of_input(params, s, x)


def process_std(params: Params, s: jax.Array, m: jax.Array, a: jax.Array) -> jax.Array:
    """Diagonal of the Cholesky factor of Sigma(s, m, a): f32[n], >= std_floor."""
    x, _ = _gru_input(params, s, m, a)
    return _process_std_of_input(params, s, x)


def _process_std_of_input(params: Params, s: jax.Array, x: jax.Array) -> jax.Array:
    """process_std given the dynamics' input x = _gru_input(...)[0] (computed once per step)."""
    c = params.config
    raw = params.module().process_noise(jnp.concatenate([s, x]))
    return _std_head(raw, c.init_process_std, c.std_floor)


def observe(params: Params, s: jax.Array) -> jax.Array:
    """h(s): s f32[n] -> predicted observation mean f32[D]."""
    return params.module().observation(s)


def obs_std(params: Params, s: jax.Array) -> jax.Array:
    """Diagonal of the Cholesky factor of Gamma(s): f32[D], >= ModelConfig.observation_std_floor."""
    c = params.config
    return _std_head(params.module().obs_noise(s), c.init_obs_std, c.observation_std_floor)


def observe_jacobian(params: Params, s: jax.Array):
    """(o f32[D], H = dh/ds f32[D, n]) by reverse mode (D << n: D backward passes)."""
    o, vjp = jax.vjp(lambda x: observe(params, x), s)
    (h,) = jax.vmap(vjp)(jnp.eye(o.shape[0], dtype=o.dtype))
    return o, h

"""Frozen configuration dataclasses for the learned world model, the filter and its training.

One value, one place: the model/filter settings live in `ModelConfig` (it travels with the
parameters as a static field, so every filter function needs only `params`), the learning settings
in `LossConfig` and `TrainConfig`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


def _check_positive(obj, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ValueError(f"{type(obj).__name__}.{name} must be > 0, got {value!r}")


FILTERS = ("ekf", "ukf")


@dataclass(frozen=True)
class ModelConfig:
    """World model sizes, noise floors, property range and filter numerics.

    The property `m` is given in physical units (`property_low`..`property_high`, e.g. kg) at the
    public API and normalised to [0, 1] inside the filter; `property_eps` and `init_property_std`
    are in normalised units. All stds are standard deviations (not variances).
    """

    latent_dim: int = 128  # n: GRU state size (the property is appended as entry n)
    obs_dim: int = 13  # D
    action_dim: int = 3  # A
    hidden_dim: int = 128  # width of the observation / noise MLPs
    n_layers: int = 5  # hidden layers of each MLP (the first projects, the others are residual)
    std_floor: float = 1e-3  # positive floor of every predicted std (process and observation)
    # Floor of the observation std alone (observation-feature units); None = std_floor. The
    # simulated sensors are noiseless, so without a floor that matches what a sensor resolves the
    # learned Gamma shrinks towards std_floor where observations are predictable (free motion),
    # and the filter then reads confident information about the property from tiny, spurious
    # sensitivities dh/dm there, which the planner seeks out (beyond the paper, which gives none).
    obs_std_floor: float | None = None
    init_process_std: float = 0.05  # process std (latent units) that the noise net outputs at init
    init_obs_std: float = 0.5  # observation std (obs units) that the noise net outputs at init
    property_low: float = 0.0  # physical units; normalised 0
    property_high: float = 1.0  # physical units; normalised 1
    property_eps: float = 1e-3  # std of the property's random-walk noise per step (normalised)
    init_property_mean: float | None = None  # physical units; None = middle of the range
    init_property_std: float = 0.3  # normalised units (a uniform prior on [0, 1] has std 0.289)
    init_state_std: float = 0.1  # std of the initial latent belief (latent units, mean 0)
    # Start the GRU's property-input weights at zero (beyond the paper, which gives no init): an
    # untrained model then claims no information about the property anywhere, instead of the
    # random init's spurious sensitivities, which the planner's argmin seeks out and the filter
    # trusts. Training grows the dependence where the data shows one.
    zero_property_input: bool = False
    # The dynamics and process-noise nets see a / action_scale (beyond the paper, which gives no
    # input scaling). Actions are metres, at most 0.05 per axis (PlanConfig.action_limit_m), so
    # at 1.0 they enter the GRU 20 times smaller than the O(1) observation features; 0.05 puts
    # them on the same footing.
    action_scale: float = 1.0
    # Gate the property's input to the dynamics (and process noise) by touch: with a value F (N),
    # the GRU and the process-noise net see g m with g = 1 while the wrist force that h predicts
    # at the latent mean (a sigma point under the UKF) differs from its reading at reset by at
    # least F, else g = 0 (models.property_gate). No object's property reaches a finger that
    # touches nothing, so no new property information enters where the model predicts no force
    # (the gate reads the prediction, not the reading, as the planner's simulated beliefs must;
    # what earlier open steps put into the covariance still flows), where the learned
    # model otherwise lets its sigma fall with time (experiments/FINDINGS.md "Does the estimator's
    # sigma follow the information?"). The same for every task. Beyond the paper. Measured: the
    # trained model predicts >= 0.5 N for a still finger, whose wrist reads none, so the gate
    # stays open there, and toppling's planner ends worse (FINDINGS "A property gated by the
    # predicted touch"). None = off.
    property_gate_force_n: float | None = None
    cov_jitter: float = 1e-6  # diagonal boost added to the innovation covariance S before Cholesky
    joseph_update: bool = False  # covariance update in Joseph form (O(n^3) more work, more robust)
    dtype: str = "float32"  # "float32" or "float64" (float64 needs jax x64 enabled)
    # The estimator's filter: "ekf", the paper's (analytic Jacobians at the mean), or "ukf", the
    # unscented variant of activetouch/ukf.py (beyond the paper; sigma points at +- sqrt(N) sigma,
    # so a property whose effect is a threshold, like toppling's, is felt away from the mean).
    # Training, the refresh, acting and evaluating all use it, and the planner's reference
    # rollout (activetouch/belief_rollout.py); its fused rollout is the EKF's, so LoopConfig
    # refuses "ukf" with the planner unless plan.rollout.implementation is "reference".
    filter: str = "ekf"

    def __post_init__(self):
        for name in ("latent_dim", "obs_dim", "action_dim", "hidden_dim", "n_layers"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"ModelConfig.{name} must be a positive int, got {value!r}")
        _check_positive(
            self,
            ("std_floor", "property_eps", "init_property_std", "init_state_std", "action_scale"),
        )
        if not self.init_process_std > self.std_floor:
            raise ValueError(
                f"ModelConfig.init_process_std must exceed std_floor={self.std_floor}, "
                f"got {self.init_process_std!r}"
            )
        if self.property_gate_force_n is not None and not (
                isinstance(self.property_gate_force_n, (int, float)) and not isinstance(self.property_gate_force_n, bool)
                and self.property_gate_force_n > 0):
            raise ValueError(f"ModelConfig.property_gate_force_n must be None or a force > 0 (N), "
                             f"got {self.property_gate_force_n!r}")
        if self.property_gate_force_n is not None and self.obs_dim < 10:
            raise ValueError(f"ModelConfig.property_gate_force_n reads the wrist force, observation features 7-9; "
                             f"obs_dim={self.obs_dim} has none")
        if self.obs_std_floor is not None and not self.obs_std_floor > 0:
            raise ValueError(f"ModelConfig.obs_std_floor must be None or > 0, got {self.obs_std_floor!r}")
        if not self.init_obs_std > self.observation_std_floor:
            raise ValueError(
                f"ModelConfig.init_obs_std must exceed the observation std floor {self.observation_std_floor}, "
                f"got {self.init_obs_std!r}"
            )
        if not self.property_high > self.property_low:
            raise ValueError(
                f"ModelConfig.property_high ({self.property_high!r}) must exceed "
                f"property_low ({self.property_low!r})"
            )
        if not self.cov_jitter >= 0:
            raise ValueError(f"ModelConfig.cov_jitter must be >= 0, got {self.cov_jitter!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"ModelConfig.dtype must be 'float32' or 'float64', got {self.dtype!r}")
        if self.filter not in FILTERS:
            raise ValueError(f"ModelConfig.filter must be one of {', '.join(FILTERS)}, got {self.filter!r}")

    @property
    def state_dim(self) -> int:
        """Size of the augmented state x = [s; m]: latent_dim + 1."""
        return self.latent_dim + 1

    @property
    def property_range(self) -> float:
        return self.property_high - self.property_low

    @property
    def observation_std_floor(self) -> float:
        """The floor of Gamma's std: obs_std_floor, else std_floor."""
        return self.std_floor if self.obs_std_floor is None else self.obs_std_floor

    def replace(self, **changes) -> "ModelConfig":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class LossConfig:
    """The paper's loss: loss = alpha * (-L_o) + L_m, minimised (per sequence, mean over batch),
    plus, beyond the paper, open_loop_weight * (-L_ol) + latent_overshoot_weight * L_lat
    + free_space_weight * L_free (activetouch.losses).

    alpha multiplies the (negated) observation log-likelihood L_o; the property NLL L_m has
    weight 1. `n_samples` is N, the reparameterised samples per step of the predicted belief.
    open_loop_weight: weight of L_ol, the likelihood of the next `open_loop_steps` observations
    (None = the whole sub-sequence) under the world model run open loop (no filter update) from
    the stored belief given the true property: what the planner's simulated worlds do. 0 = the
    paper's loss.
    latent_overshoot_weight: weight of L_lat, the squared distance of the open-loop latent path
    over the same `open_loop_steps` from the filtered latent means (latent overshooting). 0 = the
    paper's loss.
    free_space_weight: weight of L_free, the property information (nats) the filter's updates
    draw from observations whose wrist force is within `free_space_force_n` newtons of its reading
    at reset: a finger that touches nothing learns nothing of an object's property, so a sigma
    that falls there is the model's own invention, which the planner's cost rewards. 0 = the
    paper's loss.
    """

    # The paper gives no value. On the pushed-block system (seq_len 10, 4000 steps, one seed, not
    # a sweep) alpha 0.1 ended at a property MAE of 11-14 % of the prior-mean MAE, alpha 1.0 at 19 %.
    alpha: float = 0.1
    n_samples: int = 8
    open_loop_weight: float = 0.0
    open_loop_steps: int | None = None
    latent_overshoot_weight: float = 0.0
    free_space_weight: float = 0.0
    # Above the free motion's inertial and gravity-compensation residue: on random waypoints (32
    # episodes per task, untrained estimator) the median |F - F_rest| is 0.16-0.18 N; pushes and
    # rests read 1-100 N. Set it above the sensor noise where a task has noise (force_noise_std_n).
    free_space_force_n: float = 0.5

    def __post_init__(self):
        if not self.alpha >= 0:
            raise ValueError(f"LossConfig.alpha must be >= 0, got {self.alpha!r}")
        if not self.open_loop_weight >= 0:
            raise ValueError(f"LossConfig.open_loop_weight must be >= 0, got {self.open_loop_weight!r}")
        for name in ("latent_overshoot_weight", "free_space_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"LossConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.free_space_force_n > 0:
            raise ValueError(f"LossConfig.free_space_force_n must be > 0 (N), got {self.free_space_force_n!r}")
        if self.open_loop_steps is not None and not (
                isinstance(self.open_loop_steps, int) and not isinstance(self.open_loop_steps, bool)
                and self.open_loop_steps >= 1):
            raise ValueError(f"LossConfig.open_loop_steps must be None or an int >= 1, got {self.open_loop_steps!r}")
        if not (isinstance(self.n_samples, int) and self.n_samples >= 1):
            raise ValueError(f"LossConfig.n_samples must be a positive int, got {self.n_samples!r}")


@dataclass(frozen=True)
class TrainConfig:
    """Truncated-BPTT training: Adam with global-norm clipping, sub-sequences of length seq_len."""

    learning_rate: float = 1e-3
    decay_steps: int = 0  # > 0: cosine decay of the learning rate to 10 % over this many steps
    # > 0: keep an exponential moving average of the weights with this decay per train step and
    # act, plan and evaluate with it (TrainState.inference_params); beyond the paper, which uses
    # the trained weights. 0 = off.
    ema_decay: float = 0.0
    # > 0: decoupled weight decay (AdamW) of this rate on every kernel, none on biases: each step
    # shrinks a kernel by learning_rate * weight_decay of itself, so weights that the gradients
    # do not push consistently (a spurious effect of the property, say) decay towards 0. Beyond
    # the paper, which uses Adam; on toppling it did not keep a still finger's sigma up
    # (experiments/FINDINGS.md "Weight decay"). 0 = off.
    weight_decay: float = 0.0
    clip_norm: float = 10.0
    batch_size: int = 64  # sub-sequences per step
    seq_len: int = 16  # L < T, the truncated-BPTT window
    steps_per_epoch: int = 200  # train steps between belief refreshes
    # True: each window starts from the belief the CURRENT parameters give there (replayed from
    # the prior, no gradient) instead of the stored one, which older parameters gave. Beyond the
    # paper (its windows start from stored beliefs); costs T - L filter steps per window.
    refilter_start: bool = False
    refresh_chunk: int = 256  # episodes replayed at once in the belief refresh (memory bound)
    max_skipped: int = 10  # fit() raises once more steps than this were skipped as non-finite
    loss: LossConfig = LossConfig()

    def __post_init__(self):
        _check_positive(self, ("learning_rate", "clip_norm"))
        for name in ("batch_size", "seq_len", "steps_per_epoch", "refresh_chunk"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"TrainConfig.{name} must be a positive int, got {value!r}")
        if not (isinstance(self.decay_steps, int) and self.decay_steps >= 0):
            raise ValueError(f"TrainConfig.decay_steps must be an int >= 0, got {self.decay_steps!r}")
        if not (isinstance(self.ema_decay, (int, float)) and not isinstance(self.ema_decay, bool)
                and 0 <= self.ema_decay < 1):
            raise ValueError(f"TrainConfig.ema_decay must be a number in [0, 1) (0: no average), got {self.ema_decay!r}")
        if not (isinstance(self.weight_decay, (int, float)) and not isinstance(self.weight_decay, bool)
                and self.weight_decay >= 0):
            raise ValueError(f"TrainConfig.weight_decay must be a number >= 0 (0: none), got {self.weight_decay!r}")
        if not isinstance(self.refilter_start, bool):
            raise ValueError(f"TrainConfig.refilter_start must be True or False, got {self.refilter_start!r}")
        if not (isinstance(self.max_skipped, int) and self.max_skipped >= 0):
            raise ValueError(f"TrainConfig.max_skipped must be an int >= 0, got {self.max_skipped!r}")
        steps = self.loss.open_loop_steps
        if steps is not None and steps > self.seq_len:
            raise ValueError(f"TrainConfig.loss.open_loop_steps={steps} must be <= seq_len={self.seq_len}")

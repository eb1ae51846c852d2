"""Training the filter: a jitted optax step (Adam, or AdamW, after global-norm clipping) on truncated-BPTT
batches, compiled epochs (lax.scan over steps), and the host loop with belief refreshes.

The NaN rule. Inputs: `fit` (and `data.validate_batch` / `make_dataset`) reject non-finite data
with a ValueError naming the field, before anything is compiled. Inside the compiled step: when
the loss or any gradient is non-finite the update is SKIPPED (params, optimiser state and the
weights' moving average are returned unchanged, bit for bit) and COUNTED in `TrainState.skipped`
and `metrics["skipped"]`; `fit` raises FloatingPointError once more than `TrainConfig.max_skipped` steps were skipped.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from activetouch.config import TrainConfig
from activetouch.data import Batch, Dataset, refresh_beliefs, sample_batch, validate_episodes
from activetouch.losses import loss_and_metrics
from activetouch.models import Params


@struct.dataclass
class TrainState:
    """params, optax state, step and skipped-step counters (int32[]); config is static.
    `average`: the exponential moving average of params (TrainConfig.ema_decay > 0), else None."""

    params: Params
    opt_state: optax.OptState
    step: jax.Array
    skipped: jax.Array
    config: TrainConfig = struct.field(pytree_node=False)
    average: Params | None = None

    @property
    def inference_params(self) -> Params:
        """The weights the filter and the planner act and are evaluated with: the moving average
        where TrainConfig.ema_decay > 0, else the trained params."""
        return self.params if self.average is None else self.average


def _is_matrix(params: Params):
    """The weight-decay mask: True for the kernels (ndim >= 2), False for biases."""
    return jax.tree.map(lambda leaf: jnp.ndim(leaf) >= 2, params)


def make_optimizer(config: TrainConfig) -> optax.GradientTransformation:
    """Global-norm clipping, then Adam (constant or cosine-decayed learning rate); AdamW, decoupled
    weight decay on the kernels alone, where TrainConfig.weight_decay > 0."""
    lr = config.learning_rate
    if config.decay_steps > 0:
        lr = optax.cosine_decay_schedule(lr, config.decay_steps, alpha=0.1)
    adam = optax.adamw(lr, weight_decay=config.weight_decay, mask=_is_matrix) if config.weight_decay > 0 else optax.adam(lr)
    return optax.chain(optax.clip_by_global_norm(config.clip_norm), adam)


def init_train_state(params: Params, config: TrainConfig = TrainConfig()) -> TrainState:
    return TrainState(
        params=params,
        opt_state=make_optimizer(config).init(params),
        step=jnp.zeros((), jnp.int32),
        skipped=jnp.zeros((), jnp.int32),
        config=config,
        average=params if config.ema_decay > 0 else None,
    )


def _updated_average(average: Params, params: Params, step: jax.Array, decay: float) -> Params:
    """One step of the moving average of the weights, its decay ramped up as min(decay,
    (1 + step) / (10 + step)) so that the first steps are not dominated by the initial weights."""
    t = step.astype(jnp.float32)
    rate = 1.0 - jnp.minimum(decay, (1.0 + t) / (10.0 + t))
    return optax.incremental_update(params, average, rate)


def _all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]
    return jnp.stack(leaves).all()


def train_step(state: TrainState, batch: Batch, key) -> tuple[TrainState, dict]:
    """One Adam step on `batch` (see data.Batch for shapes); pure, jit it (or use
    `train_step_jit`). Returns (new state, metrics: loss, L_o, L_m, grad_norm, skipped, ...)."""
    (value, metrics), grads = jax.value_and_grad(loss_and_metrics, has_aux=True)(
        state.params, batch, key, state.config.loss
    )
    finite = jnp.isfinite(value) & _all_finite(grads)
    # Zero the gradients where non-finite so that the (discarded) update stays NaN-free too.
    safe_grads = jax.tree.map(lambda g: jnp.where(finite, g, jnp.zeros_like(g)), grads)
    updates, new_opt_state = make_optimizer(state.config).update(safe_grads, state.opt_state, state.params)
    new_params = optax.apply_updates(state.params, updates)
    keep = lambda new, old: jnp.where(finite, new, old)  # noqa: E731
    params = jax.tree.map(keep, new_params, state.params)
    step = state.step + finite.astype(jnp.int32)
    average = state.average
    if average is not None:
        average = jax.tree.map(keep, _updated_average(average, params, step, state.config.ema_decay), average)
    new_state = state.replace(
        params=params,
        opt_state=jax.tree.map(keep, new_opt_state, state.opt_state),
        step=step,
        skipped=state.skipped + (~finite).astype(jnp.int32),
        average=average,
    )
    metrics = dict(metrics, loss=value, grad_norm=optax.tree.norm(grads), skipped=(~finite).astype(jnp.int32))
    return new_state, metrics


train_step_jit = jax.jit(train_step)


def _train_epoch(state: TrainState, dataset: Dataset, key, num_steps: int, num_episodes=None, place_batch=None):
    """place_batch: optional Batch -> Batch applied to every sampled batch (e.g. a sharding
    constraint: `activetouch.sharding.sharded_train_epoch`)."""
    cfg = state.config

    def body(state, k):
        kb, kl = jax.random.split(k)
        refilter = state.params if cfg.refilter_start else None
        batch = sample_batch(dataset, kb, cfg.batch_size, cfg.seq_len, num_episodes, refilter)
        if place_batch is not None:
            batch = place_batch(batch)
        return train_step(state, batch, kl)

    return jax.lax.scan(body, state, jax.random.split(key, num_steps))


train_epoch = jax.jit(_train_epoch, static_argnums=3)
train_epoch.__doc__ = """num_steps train steps on random batches of `dataset` (of its first
`num_episodes` rows if given: traced, e.g. a partly filled replay buffer), one compiled call.
Returns (state, metrics stacked over steps)."""


def mean_over_applied_steps(metrics: dict) -> dict:
    """Per-metric mean over the steps that were applied (metrics["skipped"] == 0), so a skipped
    step's non-finite loss is never averaged in; None where every step was skipped. `skipped` itself
    is the fraction of skipped steps. metrics: name -> f[S] (one entry per train step)."""
    skipped = np.asarray(metrics["skipped"]) > 0
    out = {}
    for name, values in metrics.items():
        values = np.asarray(values)
        if name == "skipped":
            out[name] = float(np.mean(skipped))
        else:
            out[name] = float(np.mean(values[~skipped])) if (~skipped).any() else None
    return out


def fit(
    state: TrainState,
    dataset: Dataset,
    key,
    epochs: int,
    log: Callable[[int, dict], None] | None = None,
) -> tuple[TrainState, Dataset, list[dict]]:
    """The paper's inner loop: per epoch, `steps_per_epoch` train steps, then a belief refresh.
    Returns (state, dataset with refreshed beliefs, per-epoch mean metrics). Raises
    FloatingPointError once more than `max_skipped` steps had non-finite loss or gradients."""
    cfg = state.config
    validate_episodes(state.params.config, dataset.obs, dataset.actions, dataset.property)
    if cfg.seq_len >= dataset.horizon:
        raise ValueError(f"TrainConfig.seq_len={cfg.seq_len} must be < the episode length T={dataset.horizon}")
    history = []
    for epoch in range(epochs):
        key, k = jax.random.split(key)
        state, metrics = train_epoch(state, dataset, k, cfg.steps_per_epoch)
        dataset = refresh_beliefs(state.params, dataset, min(cfg.refresh_chunk, dataset.n_episodes))
        summary = mean_over_applied_steps(metrics)
        summary["skipped_total"] = int(state.skipped)
        history.append(summary)
        if log is not None:
            log(epoch, summary)
        if int(state.skipped) > cfg.max_skipped:
            raise FloatingPointError(
                f"{int(state.skipped)} train steps had a non-finite loss or gradient "
                f"(TrainConfig.max_skipped={cfg.max_skipped}); parameters were kept at the last finite step"
            )
    return state, dataset, history

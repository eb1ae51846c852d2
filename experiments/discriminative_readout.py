"""Is it the data or the estimator? A discriminative recurrent read-out of the property.

The learned EKF (the paper's estimator) reads the property only through a generative model: the
property drives the dynamics, the dynamics the predicted observations, and the filter inverts
them. This diagnostic (not part of the method) asks how much a learner without that structure
reads from the same episodes: a GRU over the features and actions of each step, whose head gives
a Gaussian (mean, sigma) of the normalised property after every step, trained on the same
negative log likelihood as the paper's property loss (summed over the steps), held out on fresh
episodes. If it reads the property far better than the EKF does from the same `--train`
episodes (`offline_estimator.py`, same task, motion and seed), the estimator, not the data, is
what limits; if it stops where the EKF stops, what limits is how learnable the data are at that
budget, for both learners.

    python experiments/discriminative_readout.py --task toppling --motion random --train 304
    python experiments/discriminative_readout.py --task mass --motion random --train 960
    python experiments/discriminative_readout.py --task mass --train 960 --config plan.waypoint_switch_prob=0.05

With `--config KEY=VALUE` (the loop config's fields, as in `offline_estimator.py`) the episodes
come from another motion, e.g. other random waypoints: how learnable are its data?

Episodes are drawn exactly as `offline_estimator.py` draws them (training seed S, held-out seed
S + 1000), so its tables are the EKF's side of the comparison. MAE is a fraction of the
property's range at the final step (0.25 = always answering the middle).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from offline_estimator import error_summary, refuse_non_finite  # experiments/offline_estimator.py (this folder)
from random_reach import collect_episodes  # experiments/random_reach.py (this folder)

from activetouch.loop_config import apply_overrides
from activetouch.mpc import PlanConfig
from activetouch.presets import CPU_TASKS, cpu_config

ACTION_SCALE_M = PlanConfig().action_limit_m  # m per input unit of an action: the default per-step clip, 0.05


class ReadOut(nnx.Module):
    """GRU over [features, action / ACTION_SCALE_M] f32[B, T, D + 3] -> the normalised property's
    mean and log sigma after every step, f32[B, T] each."""

    def __init__(self, input_dim: int, hidden_dim: int, *, rngs: nnx.Rngs):
        self.rnn = nnx.RNN(nnx.GRUCell(input_dim, hidden_dim, rngs=rngs))
        self.head = nnx.Linear(hidden_dim, 2, rngs=rngs)

    def __call__(self, inputs):
        out = self.head(self.rnn(inputs))
        return out[..., 0], out[..., 1]


def gaussian_nll(mean, log_sigma, target):
    """Mean over episodes of the summed (over T) Gaussian negative log likelihood (nats) of `target`
    f32[B] under (mean, exp(log_sigma)) f32[B, T], all in normalised property units (range 1); the
    constant dropped."""
    z = (target[:, None] - mean) * jnp.exp(-log_sigma)
    return jnp.mean(jnp.sum(0.5 * z**2 + log_sigma, axis=1))


def inputs_of(episodes) -> np.ndarray:
    """f32[B, T, D + 3], unitless: each step's features and its action (the one taken before that
    reading, m / ACTION_SCALE_M)."""
    return np.concatenate([episodes.obs, episodes.actions / ACTION_SCALE_M], axis=-1).astype(np.float32)


def fit(model: ReadOut, x, y, steps: int, batch: int, lr: float, seed: int, every: int):
    """Trains `model` in place with Adam(`lr`) on `steps` random batches of `batch` of the episodes
    x f32[B, T, D'], y f32[B] (normalised property); after every `every` steps yields (steps so far,
    mean loss over them). Raises FloatingPointError on a non-finite loss, naming the step."""
    optimizer = nnx.Optimizer(model, optax.adam(lr), wrt=nnx.Param)

    @nnx.jit
    def step(model, optimizer, x, y):
        loss, grads = nnx.value_and_grad(lambda m: gaussian_nll(*m(x), y))(model)
        optimizer.update(model, grads)
        return loss

    rng, losses = np.random.default_rng(seed), []
    for i in range(1, steps + 1):
        pick = rng.choice(len(y), batch, replace=False)
        losses.append(float(step(model, optimizer, x[pick], y[pick])))
        if not np.isfinite(losses[-1]):
            raise FloatingPointError(f"step {i}: non-finite loss {losses[-1]}")
        if i % every == 0:
            yield i, float(np.mean(losses[-every:]))


@nnx.jit
def _final(model, x):
    mean, log_sigma = model(x)
    return mean[:, -1], jnp.exp(log_sigma[:, -1])


def final_estimates(model: ReadOut, x) -> tuple[np.ndarray, np.ndarray]:
    """The read-out's normalised property mean and sigma after the last step, f64[B] each."""
    return tuple(np.asarray(a, np.float64) for a in _final(model, x))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="toppling", choices=CPU_TASKS)
    p.add_argument("--motion", default="random", choices=("random", "hand"))
    p.add_argument("--train", type=int, default=304, help="training episodes")
    p.add_argument("--test", type=int, default=200, help="held-out episodes")
    p.add_argument("--hidden", type=int, default=64, help="GRU width")
    p.add_argument("--steps", type=int, default=6000, help="Adam steps")
    p.add_argument("--every", type=int, default=500, help="report every this many steps")
    p.add_argument("--batch", type=int, default=32, help="episodes per step")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of the config, e.g. plan.waypoint_switch_prob=0.05 (repeatable)")
    args = p.parse_args(argv)
    if min(args.train, args.test, args.hidden, args.steps, args.every, args.batch) < 1 or args.lr <= 0:
        raise SystemExit("--train, --test, --hidden, --steps, --every, --batch and --lr must be positive")
    if args.batch > args.train:
        raise SystemExit(f"--batch ({args.batch}) exceeds --train ({args.train})")
    if args.steps % args.every:
        raise SystemExit(f"--steps ({args.steps}) must be a multiple of --every ({args.every}), so that the final model is reported")
    try:
        config = apply_overrides(cpu_config(args.task, args.motion, args.seed), args.config).resolved()
    except ValueError as err:
        raise SystemExit(f"--config: {err}") from None
    low, high = config.task_config().property_range
    width = high - low
    train = collect_episodes(args.task, args.motion, {}, args.train, args.seed, args.config)
    test = collect_episodes(args.task, args.motion, {}, args.test, args.seed + 1000, args.config + ["twins=false"])
    refuse_non_finite({"training": train, "held-out": test})
    normalise = lambda prop: ((prop - low) / width - 0.5).astype(np.float32)  # noqa: E731  [-0.5, 0.5]
    x_train, y_train = jnp.asarray(inputs_of(train)), jnp.asarray(normalise(train.prop))
    x_test = jnp.asarray(inputs_of(test))

    model = ReadOut(x_train.shape[-1], args.hidden, rngs=nnx.Rngs(args.seed))

    def summary(x, prop):
        mean, sigma = final_estimates(model, x)
        return error_summary(low + (mean + 0.5) * width, prop, width), sigma.mean()

    changes = f" with {', '.join(args.config)}" if args.config else ""
    print(f"{args.task}, {args.motion}{changes}: a GRU read-out ({args.hidden} wide) on {args.train} training episodes, "
          f"{args.test} held out; batches of {args.batch}, Adam {args.lr:g}; MAE / range at the final step")
    print("| steps | held-out MAE | +- SE | bias | corr | training MAE | mean final sigma / range | loss | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    start = time.time()
    try:
        for i, loss in fit(model, x_train, y_train, args.steps, args.batch, args.lr, args.seed, args.every):
            held_out, sigma = summary(x_test, test.prop)
            in_sample, _ = summary(x_train, train.prop)
            print(f"| {i} | {held_out['mae']:.3f} | {held_out['se']:.3f} | {held_out['bias']:+.3f} | "
                  f"{held_out['corr']:+.2f} | {in_sample['mae']:.3f} | {sigma:.3f} | {loss:.2f} "
                  f"| {time.time() - start:.0f} |", flush=True)
    except FloatingPointError as err:
        raise SystemExit(str(err)) from None


if __name__ == "__main__":
    main()

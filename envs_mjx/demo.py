"""`demo_rollout`: one hand-engineered episode on the CPU and a summary of what the sensors saw."""

from __future__ import annotations

import jax
import numpy as np

from envs_mjx.registry import make


def demo_rollout(task_name: str, backend: str = "c", seed: int = 0, **overrides) -> dict:
    """Roll out the task's hand-engineered policy for one episode.

    Returns a dict: task, property_name, property (ground truth, physical units), episode_params
    (the task's other drawn parameters, e.g. toppling's foot length and masses; {} for most), steps,
    force_n {min, max, mean} f[3] per axis of the wrist F/T, torque_nm likewise, joint_range_rad
    (max - min per joint, f[7]), tip_start_m / tip_end_m f[3], first_contact_step (first env step
    whose |F/T force - its initial value| exceeds 2 N, or None), obs_finite.
    backend "c" (default, fast) or "mjx" (compiles the env first: about a minute on a CPU).
    """
    key = jax.random.key(seed)
    if backend == "c":
        env = make(task_name, backend="c", batch=1, nthread=1, **overrides)
        obs0 = env.reset(key)[0]
        prop = float(env.prop[0])
        params = {k: float(v[0]) for k, v in env.episode_params.items()}
        tip0 = env.tip_pos[0].copy()
        obs = np.stack([env.step(env.policy())[0] for _ in range(env.world.episode_steps)])
        tip1 = env.tip_pos[0].copy()
        env.close()
    elif backend == "mjx":
        env = make(task_name, backend="mjx", **overrides)
        state = jax.jit(env.reset)(key)
        final, obs = jax.jit(env.policy_rollout, static_argnums=1)(state, env.episode_steps)
        obs0, prop, tip0, tip1 = (np.asarray(state.obs), float(state.prop), np.asarray(state.tip_pos),
                                  np.asarray(final.tip_pos))
        params = {k: float(v) for k, v in state.episode_params.items()}
        obs = np.asarray(obs)
    else:
        raise ValueError(f"unknown backend {backend!r}; valid choices: c, mjx")
    force, torque = obs[:, 7:10], obs[:, 10:13]
    contact = np.linalg.norm(force - obs0[7:10], axis=1) > 2.0
    stats = lambda x: {"min": x.min(0).round(3).tolist(), "max": x.max(0).round(3).tolist(),  # noqa: E731
                       "mean": x.mean(0).round(3).tolist()}
    return {
        "task": task_name,
        "property_name": type(env.task).property_name,
        "property": prop,
        "episode_params": params,
        "steps": int(obs.shape[0]),
        "force_n": stats(force),
        "torque_nm": stats(torque),
        "joint_range_rad": np.ptp(obs[:, :7], axis=0).round(4).tolist(),
        "tip_start_m": np.round(tip0, 4).tolist(),
        "tip_end_m": np.round(tip1, 4).tolist(),
        "first_contact_step": int(np.argmax(contact)) + 1 if contact.any() else None,
        "obs_finite": bool(np.isfinite(obs).all()),
    }

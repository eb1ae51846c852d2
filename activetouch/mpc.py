"""Information-gathering MPC (paper section 3.2): random-shooting over simulated beliefs.

    plan(params, belief, key, config) -> (action f32[A], PlanInfo)

1. K candidate action sequences f32[K, H, A] drawn from a Gaussian random walk with stationary
   std `action_std_m` (the paper: 10 cm) and step-to-step correlation `action_correlation` rho:
   r_t = rho r_{t-1} + sqrt(1 - rho^2) action_std_m eps_t, eps_t ~ N(0, I); the actions are r_t
   clipped per axis to +-action_limit_m (what the robot executes) and, when a `tip_position` is
   passed and the config has a workspace box, so that the tip's predicted path stays inside it
   (`clip_to_workspace`). rho = 0 gives i.i.d. N(0, std^2) deltas (the walk is then that of the
   commanded target, summed over steps); rho > 0 makes the delta itself persistent, the walk
   starting from `walk_start` (the raw r of the action just executed: a controller's memory), so
   that executed actions under an uninformative cost form the same walk.
1b. With `candidates="waypoint"` (beyond the paper) candidate k instead reaches straight for a
   target g_k drawn uniformly in the workspace box: a_t = clip(g_k - p_t, +-action_limit_m) along
   the predicted tip path p_{t+1} = p_t + tip_gain a_t (`sample_waypoints`). The warm start and
   the clips are those of the walk. With `waypoint_min_speed_m` set, each candidate also draws its
   own per-axis step limit s_k uniform in [waypoint_min_speed_m, action_limit_m] and reaches with
   clip(g_k - p_t, +-s_k): slow reaches (a gentle, steady push) and fast ones.
2. One simulated world per plan (common random numbers, default): a state x_0 ~ b_0 and process
   and observation noise shared by all K candidates, so candidates differ only by their actions.
   With `shared_worlds` = M > 1 (beyond the paper, which samples states from the belief but gives
   no count), M such worlds, shared by all candidates, and each candidate's log sigma is the mean
   over them: an estimate of the expected cost instead of one sample of it.
3. For every candidate, the fused belief rollout (`activetouch.belief_rollout`) gives
   log sigma^m_t, t = 1..H; the cost is J = sum_t log sigma^m_t (normalised units; the argmin is
   the same in physical units).
4. The first action of the cheapest sequence is returned (receding horizon: call again next step).

Beyond the paper (both off by default): `warm_start=` the previous plan's best sequence (shifted
by one step, the last action repeated, replaces one random candidate), and `cem_iterations > 0`,
which spends the same K rollouts in rounds, re-sampling each round around the elite set
(cross-entropy method). Every evaluated candidate stays in the argmin, so the returned sequence
is the cheapest of all K.

Speed: the rollout never builds a Jacobian by autodiff over the latent (analytic GRU Jacobian,
D = 13 reverse passes for the observation model), keeps the augmented covariance in blocks, and
skips the predicted covariance of the last `rollout.implicit_steps` steps; `rollout.small_solve`
picks how the 13 x 13 innovation covariance is factored (LAPACK-style calls or an unrolled,
fusible loop); see `belief_rollout.RolloutConfig` and `python -m activetouch bench plan`. A new
planner (CEM, MPPI, gradient-based) reuses that engine through `PlanConfig.rollout`.

Batching over environments is the caller's `jax.vmap` over (belief, key[, tip_position]); see
`plan_batch`. `plan_jit` is `plan` jitted with the config static: it compiles once per config.
NaN costs are never chosen; they are counted in `PlanInfo.num_nan_costs`, and if all K are NaN the
returned action is NaN.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from activetouch.belief_rollout import (
    RolloutConfig,
    RolloutNoise,
    candidate_log_sigmas,
    sample_states,
)


CANDIDATE_KINDS = ("walk", "waypoint")


@dataclass(frozen=True)
class PlanConfig:
    """Planner settings. Lengths in metres; `horizon` in env steps (the paper gives none)."""

    num_candidates: int = 256  # K (thousands on a GPU)
    horizon: int = 10  # H
    action_std_m: float = 0.10  # std of each random-walk step (paper: 10 cm)
    action_limit_m: float = 0.05  # per-axis clip of each action (robosuite OSC_POSITION delta)
    # rho of the walk (module doc 1). 0 = i.i.d. deltas. The impedance servo re-anchors its target on
    # the measured tip every env step, so a delta held for k steps moves the tip ~ tip_gain * k * delta
    # while i.i.d. deltas mostly cancel: rho > 0 lets candidates travel (beyond the paper, which
    # gives only the walk's 10 cm std).
    action_correlation: float = 0.0
    # "walk": the paper's random-walk candidates (module doc 1). "waypoint" (beyond the paper): each
    # candidate reaches straight for a target drawn uniformly in the workspace box (module doc 1b),
    # so that every candidate travels (a walk's i.i.d. deltas mostly cancel) and the K candidates
    # cover the box within the horizon; needs tip_position and a workspace box.
    candidates: str = "walk"
    # The random controller's waypoint motion (candidates="waypoint"): each env step, a new target
    # with this probability (and at t = 0). 0.2 (5 steps per target on average): random waypoint
    # motion then makes the informative contact in 44-46 % of episodes on height, mass and friction,
    # against 5-19 % for the random walk (experiments/random_reach.py).
    waypoint_switch_prob: float = 0.2
    # None: every waypoint reach moves at the full action_limit_m per axis. A value: each reach (a
    # candidate, or a target of the random controller) draws its own per-axis step limit uniform in
    # [waypoint_min_speed_m, action_limit_m] (module doc 1b), so that the motions include gentle,
    # steady pushes, which carry a cube's mass and friction (a 5 cm delta drives ~50 N into it).
    waypoint_min_speed_m: float | None = None
    # Tip displacement per commanded metre per env step in free motion (measured on the robot's
    # servo: tests/test_envs_robot.py), used only to predict the tip path for the workspace clip.
    tip_gain: float = 0.22
    workspace_low_m: tuple[float, ...] | None = None  # absolute box for the tip, used with tip_position
    workspace_high_m: tuple[float, ...] | None = None
    common_random_numbers: bool = True  # simulated worlds shared by all candidates (else one per candidate)
    # With common_random_numbers: how many simulated worlds (a state x_0 ~ b_0 and noise) every
    # candidate is rolled out in; its cost is the mean over them (module doc 2). 1: one world, as
    # before this option. More worlds estimate the expected cost, so that the argmin over many
    # candidates picks less often the one that happens to look informative in a single sample.
    shared_worlds: int = 1
    cem_iterations: int = 0  # 0 = the paper's random shooting; else rounds of CEM re-sampling
    cem_elite_fraction: float = 0.1  # elites = this fraction of the candidates evaluated so far
    cem_min_std_m: float = 0.005  # floor of the CEM sampling std
    # How each candidate's belief is simulated (belief_rollout.RolloutConfig): the engine any
    # planner reuses; its choices change speed, not the plan.
    rollout: RolloutConfig = RolloutConfig()

    def __post_init__(self):
        for name in ("num_candidates", "horizon", "shared_worlds"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"PlanConfig.{name} must be an int >= 1, got {value!r}")
        if not 0.0 <= self.action_correlation < 1.0:
            raise ValueError(f"PlanConfig.action_correlation must be in [0, 1), got {self.action_correlation!r}")
        if self.candidates not in CANDIDATE_KINDS:
            raise ValueError(f"PlanConfig.candidates must be one of {CANDIDATE_KINDS}, got {self.candidates!r}")
        if not 0.0 <= self.waypoint_switch_prob <= 1.0:
            raise ValueError(f"PlanConfig.waypoint_switch_prob must be in [0, 1], got {self.waypoint_switch_prob!r}")
        if self.waypoint_min_speed_m is not None and not 0.0 < self.waypoint_min_speed_m <= self.action_limit_m:
            raise ValueError(f"PlanConfig.waypoint_min_speed_m must be in (0, action_limit_m = {self.action_limit_m}] "
                             f"or None, got {self.waypoint_min_speed_m!r}")
        if not 0.0 < self.tip_gain <= 1.0:
            raise ValueError(f"PlanConfig.tip_gain must be in (0, 1], got {self.tip_gain!r}")
        for name in ("action_std_m", "action_limit_m", "cem_min_std_m"):
            value = getattr(self, name)
            if not value >= 0:
                raise ValueError(f"PlanConfig.{name} must be >= 0, got {value!r}")
        if (self.workspace_low_m is None) != (self.workspace_high_m is None):
            raise ValueError("PlanConfig.workspace_low_m and workspace_high_m must be given together")
        if self.workspace_low_m is not None:
            if len(self.workspace_low_m) != len(self.workspace_high_m) or not all(
                lo <= hi for lo, hi in zip(self.workspace_low_m, self.workspace_high_m)
            ):
                raise ValueError(
                    f"PlanConfig.workspace_low_m {self.workspace_low_m!r} must be <= "
                    f"workspace_high_m {self.workspace_high_m!r} per axis"
                )
        if not (isinstance(self.cem_iterations, int) and self.cem_iterations >= 0):
            raise ValueError(f"PlanConfig.cem_iterations must be an int >= 0, got {self.cem_iterations!r}")
        if self.cem_iterations and self.num_candidates // (self.cem_iterations + 1) < 2:
            raise ValueError(
                f"PlanConfig.num_candidates={self.num_candidates} is too small for "
                f"cem_iterations={self.cem_iterations} (needs >= 2 candidates per round)"
            )
        if not 0 < self.cem_elite_fraction <= 1:
            raise ValueError(f"PlanConfig.cem_elite_fraction must be in (0, 1], got {self.cem_elite_fraction!r}")
        if self.shared_worlds > 1 and not self.common_random_numbers:
            raise ValueError(f"PlanConfig.shared_worlds={self.shared_worlds} needs common_random_numbers=True "
                             "(without it every candidate has its own world)")
        if not isinstance(self.rollout, RolloutConfig):
            raise ValueError(f"PlanConfig.rollout must be a belief_rollout.RolloutConfig, got {self.rollout!r}")

    @property
    def round_sizes(self) -> tuple[int, ...]:
        """Candidates per CEM round (one round for random shooting); they sum to num_candidates."""
        rounds = self.cem_iterations + 1
        base = self.num_candidates // rounds
        return (self.num_candidates - base * (rounds - 1),) + (base,) * (rounds - 1)

    def replace(self, **changes) -> "PlanConfig":
        return dataclasses.replace(self, **changes)


class PlanInfo(NamedTuple):
    """What a plan saw. costs f32[K] (sum_t log sigma^m_t, normalised units), candidates
    f32[K, H, A], best_index i32[], best_cost f32[], best_sequence f32[H, A], best_log_sigma
    f32[H], num_nan_costs i32[], best_walk f32[H, A] (the raw walk r_t behind best_sequence, before
    any clip: the controller's memory for the next plan's walk_start and warm_start)."""

    costs: jax.Array
    candidates: jax.Array
    best_index: jax.Array
    best_cost: jax.Array
    best_sequence: jax.Array
    best_log_sigma: jax.Array
    num_nan_costs: jax.Array
    best_walk: jax.Array


def clip_to_workspace(actions: jax.Array, tip_position: jax.Array, low, high, tip_gain: float = 1.0) -> jax.Array:
    """Actions f32[..., H, A] as the robot executes them from tip_position f32[A] (m): the servo
    target tip + a is clipped into [low, high] per axis (envs_mjx.world.servo_ctrl), and the tip
    then moves by tip_gain times the executed delta (the predicted path, p_{t+1} = p_t + gain a'_t).
    tip_gain = 1 clips the summed deltas (the commanded target path). Clipping positions is
    1-Lipschitz, so per-step action limits still hold; in-box paths are unchanged."""
    low = jnp.asarray(low, actions.dtype)
    high = jnp.asarray(high, actions.dtype)
    shape = actions.shape[:-2] + actions.shape[-1:]
    low, high = jnp.broadcast_to(low, shape), jnp.broadcast_to(high, shape)
    tip = jnp.clip(jnp.broadcast_to(tip_position, shape), low, high)

    def step(p, a):
        executed = jnp.clip(p + a, low, high) - p
        return p + tip_gain * executed, executed

    _, executed = jax.lax.scan(step, tip, jnp.moveaxis(actions, -2, 0))
    return jnp.moveaxis(executed, 0, -2)


def executable_actions(walks, config: PlanConfig, tip_position=None):
    """Raw walks f32[..., H, A] -> executable actions: the per-axis limit, then the workspace."""
    actions = jnp.clip(walks, -config.action_limit_m, config.action_limit_m)
    if tip_position is not None and config.workspace_low_m is not None:
        actions = clip_to_workspace(actions, tip_position, config.workspace_low_m, config.workspace_high_m,
                                    config.tip_gain)
    return actions


def sample_walks(key, config: PlanConfig, action_dim: int, num=None, walk_start=None, dtype=jnp.float32):
    """Raw random walks r f32[num, H, A] (module doc 1), before any clip; num defaults to K.
    walk_start: optional f32[A], r_{-1} (used only when action_correlation > 0; default 0)."""
    num = config.num_candidates if num is None else num
    eps = config.action_std_m * jax.random.normal(key, (num, config.horizon, action_dim), dtype)
    rho = config.action_correlation
    if rho == 0.0:
        return eps
    start = jnp.zeros((action_dim,), dtype) if walk_start is None else jnp.asarray(walk_start, dtype)

    def step(r, e):
        r = rho * r + (1.0 - rho ** 2) ** 0.5 * e
        return r, r

    _, walks = jax.lax.scan(step, jnp.broadcast_to(start, (num, action_dim)), jnp.swapaxes(eps, 0, 1))
    return jnp.swapaxes(walks, 0, 1)


def reach_actions(targets, tip_position, config: PlanConfig, speeds=None):
    """Straight reaches f32[N, H, A] from tip_position f32[A] to targets f32[N, A] (m): each step
    the delta to the target clipped per axis to +-speeds f32[N] (m; default action_limit_m),
    along the predicted tip path (module doc 1b)."""
    lim = config.action_limit_m if speeds is None else speeds[:, None]

    def step(p, _):
        a = jnp.clip(targets - p, -lim, lim)
        return p + config.tip_gain * a, a

    tip = jnp.broadcast_to(jnp.asarray(tip_position, targets.dtype), targets.shape)
    _, actions = jax.lax.scan(step, tip, None, length=config.horizon)
    return jnp.swapaxes(actions, 0, 1)


def uniform_in_box(key, config: PlanConfig, shape, dtype=jnp.float32):
    """Points f32[*shape, A] uniform in the workspace box (m)."""
    low = jnp.asarray(config.workspace_low_m, dtype)
    high = jnp.asarray(config.workspace_high_m, dtype)
    u = jax.random.uniform(key, tuple(shape) + low.shape, dtype)
    return jnp.broadcast_to(low, u.shape) + jnp.broadcast_to(high - low, u.shape) * u


def waypoint_speeds(key, config: PlanConfig, shape, dtype=jnp.float32):
    """Per-axis step limits f32[*shape] (m) of waypoint reaches, uniform in
    [waypoint_min_speed_m, action_limit_m] (config.waypoint_min_speed_m must be set)."""
    return jax.random.uniform(key, tuple(shape), dtype, config.waypoint_min_speed_m, config.action_limit_m)


def sample_waypoints(key, config: PlanConfig, tip_position, num=None, dtype=jnp.float32):
    """Waypoint candidates f32[num, H, A] (module doc 1b): reaches to targets uniform in the box,
    each at its own speed when waypoint_min_speed_m is set."""
    num = config.num_candidates if num is None else num
    if config.waypoint_min_speed_m is None:  # the key as before the option existed
        return reach_actions(uniform_in_box(key, config, (num,), dtype), tip_position, config)
    k_target, k_speed = jax.random.split(key)
    targets = uniform_in_box(k_target, config, (num,), dtype)
    return reach_actions(targets, tip_position, config, waypoint_speeds(k_speed, config, (num,), dtype))


def sample_candidates(key, config: PlanConfig, action_dim: int, tip_position=None, num=None, dtype=jnp.float32,
                      walk_start=None):
    """Random-walk candidates f32[num, H, A] (num defaults to K), clipped (see module doc)."""
    return executable_actions(sample_walks(key, config, action_dim, num, walk_start, dtype), config, tip_position)


def shift_sequence(sequence: jax.Array) -> jax.Array:
    """Warm start: drop the executed first action, repeat the last one. f32[H, A] -> f32[H, A]."""
    return jnp.concatenate([sequence[1:], sequence[-1:]], axis=0)


def _worlds(key, params, belief, config: PlanConfig, num: int):
    """Sampled true states f32[num, n+1] and noise (leading axis num; num = 1 with CRN)."""
    c = params.config
    dtype = belief.mean.dtype
    k_x, k_w, k_v = jax.random.split(key, 3)
    x0 = sample_states(belief, jax.random.normal(k_x, (num, c.state_dim), dtype))
    noise = RolloutNoise(
        process=jax.random.normal(k_w, (num, config.horizon, c.state_dim), dtype),
        obs=jax.random.normal(k_v, (num, config.horizon, c.obs_dim), dtype),
    )
    return x0, noise


def vmap_candidates(rollout_one, params, belief, candidates, x0, noise, per_candidate_world: bool):
    """log sigma f32[N, H] of `rollout_one(params, belief, sequence, x0, noise)` over candidates
    f32[N, H, A]; x0/noise are shared by all (common random numbers) or one per candidate.
    The default candidate map of `plan`; `activetouch.sharding` swaps in a device-split one."""
    world_axis = 0 if per_candidate_world else None
    return jax.vmap(rollout_one, in_axes=(None, None, 0, world_axis, world_axis))(
        params, belief, candidates, x0, noise
    )


def _evaluate(params, belief, candidates, worlds, world_offset: int, config: PlanConfig, map_candidates):
    """Costs f32[N] and log sigmas f32[N, H] of candidates f32[N, H, A]."""

    def in_one_world(p, b, seq, x, nz):
        return candidate_log_sigmas(p, b, x, seq, nz, config.rollout)

    def in_shared_worlds(p, b, seq, xs, nzs):  # worlds with a leading axis M: the mean log sigma
        return jnp.mean(jax.vmap(in_one_world, in_axes=(None, None, None, 0, 0))(p, b, seq, xs, nzs), axis=0)

    rollout_one = in_one_world
    x0, noise = worlds
    if config.common_random_numbers and config.shared_worlds == 1:
        x0, noise = x0[0], jax.tree.map(lambda a: a[0], noise)
    elif config.common_random_numbers:
        rollout_one = in_shared_worlds
    else:
        n = candidates.shape[0]
        x0 = x0[world_offset : world_offset + n]
        noise = jax.tree.map(lambda a: a[world_offset : world_offset + n], noise)
    log_sigma = map_candidates(rollout_one, params, belief, candidates, x0, noise,
                               not config.common_random_numbers)
    return jnp.sum(log_sigma, axis=-1), log_sigma


def _check_inputs(params, belief, config: PlanConfig, tip_position, warm_start, walk_start=None):
    c = params.config
    n1 = c.state_dim
    if not isinstance(config, PlanConfig):
        raise TypeError(f"config must be a PlanConfig, got {type(config).__name__}")
    if belief.mean.shape != (n1,) or belief.cov.shape != (n1, n1):
        raise ValueError(
            f"belief must have mean f32[{n1}] and cov f32[{n1},{n1}] (unbatched; vmap for batches), "
            f"got {belief.mean.shape} and {belief.cov.shape}"
        )
    if warm_start is not None and warm_start.shape != (config.horizon, c.action_dim):
        raise ValueError(f"warm_start must be f32[{config.horizon},{c.action_dim}], got {warm_start.shape}")
    if walk_start is not None and jnp.shape(walk_start) != (c.action_dim,):
        raise ValueError(f"walk_start must be f32[{c.action_dim}], got {jnp.shape(walk_start)}")
    if config.candidates == "waypoint" and (tip_position is None or config.workspace_low_m is None):
        raise ValueError("PlanConfig.candidates='waypoint' needs tip_position and a workspace box "
                         "(workspace_low_m/high_m)")
    if tip_position is not None:
        if config.workspace_low_m is None:
            raise ValueError("tip_position given but PlanConfig has no workspace box (workspace_low_m/high_m)")
        if tip_position.shape != (c.action_dim,) or len(config.workspace_low_m) != c.action_dim:
            raise ValueError(
                f"tip_position f32[{c.action_dim}] and a {c.action_dim}-axis workspace box expected, got "
                f"{tip_position.shape} and {len(config.workspace_low_m)} axes"
            )


def plan(params, belief, key, config: PlanConfig = PlanConfig(), *, tip_position=None, warm_start=None,
         walk_start=None, map_candidates=vmap_candidates):
    """One receding-horizon planning step.

    params: anything the filter accepts (learned `models.Params`, or a synthetic system);
    belief: Belief(mean f32[n+1], cov f32[n+1, n+1]) (property last, normalised);
    key: PRNG key; tip_position: optional f32[A] current fingertip position (metres), used only
    to clip candidates to the config's workspace box (the belief does not know it);
    warm_start: optional f32[H, A], the previous call's `info.best_walk` (shifted by one step here);
    walk_start: optional f32[A], r_{-1} of the candidates' walk (the raw walk value of the action
    just executed, `info.best_walk[0]` of the previous call; used when action_correlation > 0);
    map_candidates: how the belief rollouts map over candidates (`vmap_candidates`; see
    `activetouch.sharding.plan_sharded` for the candidates split over devices).
    Returns (action f32[A], PlanInfo). Pure; jit with `config` static (`plan_jit`).
    """
    _check_inputs(params, belief, config, tip_position, warm_start, walk_start)
    a_dim = params.config.action_dim
    dtype = belief.mean.dtype
    k_worlds, k_cand = jax.random.split(key)
    num_worlds = config.shared_worlds if config.common_random_numbers else config.num_candidates
    worlds = _worlds(k_worlds, params, belief, config, num_worlds)
    round_keys = jax.random.split(k_cand, len(config.round_sizes))

    # Round 0: the paper's random-walk candidates, or waypoint reaches (plus the shifted previous plan).
    if config.candidates == "waypoint":
        walks = sample_waypoints(round_keys[0], config, tip_position, config.round_sizes[0], dtype)
    else:
        walks = sample_walks(round_keys[0], config, a_dim, config.round_sizes[0], walk_start, dtype)
    if warm_start is not None:
        walks = walks.at[0].set(shift_sequence(warm_start.astype(dtype)))
    candidates = executable_actions(walks, config, tip_position)
    costs, log_sigma = _evaluate(params, belief, candidates, worlds, 0, config, map_candidates)

    # CEM rounds: Gaussian per (step, axis) fitted to the elites among everything evaluated so far.
    for r, size in enumerate(config.round_sizes[1:], start=1):
        num_elite = max(1, int(config.cem_elite_fraction * candidates.shape[0]))
        safe = jnp.where(jnp.isnan(costs), jnp.inf, costs)
        elite = candidates[jnp.argsort(safe)[:num_elite]]
        mean = jnp.mean(elite, axis=0)
        std = jnp.maximum(jnp.std(elite, axis=0), config.cem_min_std_m)
        draws = mean[None] + std[None] * jax.random.normal(round_keys[r], (size,) + mean.shape, dtype)
        new = executable_actions(draws, config, tip_position)
        new_costs, new_log_sigma = _evaluate(params, belief, new, worlds, candidates.shape[0], config,
                                              map_candidates)
        walks = jnp.concatenate([walks, draws])
        candidates = jnp.concatenate([candidates, new])
        costs = jnp.concatenate([costs, new_costs])
        log_sigma = jnp.concatenate([log_sigma, new_log_sigma])

    is_nan = jnp.isnan(costs)
    best = jnp.argmin(jnp.where(is_nan, jnp.inf, costs))
    all_nan = jnp.all(is_nan)
    best_sequence = candidates[best]
    action = jnp.where(all_nan, jnp.nan, best_sequence[0])
    info = PlanInfo(
        costs=costs,
        candidates=candidates,
        best_index=best,
        best_cost=jnp.where(all_nan, jnp.nan, costs[best]),
        best_sequence=best_sequence,
        best_log_sigma=log_sigma[best],
        num_nan_costs=jnp.sum(is_nan.astype(jnp.int32)),
        best_walk=walks[best],
    )
    return action, info


plan_jit = jax.jit(plan, static_argnames=("config", "map_candidates"))
"""`plan` compiled with `config` static: one compilation per (config, shapes)."""


def plan_batch(params, beliefs, keys, config: PlanConfig = PlanConfig(), *, tip_positions=None, warm_starts=None,
               walk_starts=None):
    """`plan` vmapped over environments: beliefs with leading axis B, keys [B], optional
    tip_positions f32[B, A], warm_starts f32[B, H, A] and walk_starts f32[B, A]. Each env plans
    its own K candidates."""
    extra = (tip_positions, warm_starts, walk_starts)
    in_axes = (0, 0) + tuple(None if x is None else 0 for x in extra)

    def one(belief, key, tip, warm, walk):
        return plan(params, belief, key, config, tip_position=tip, warm_start=warm, walk_start=walk)

    return jax.vmap(one, in_axes=in_axes)(beliefs, keys, *extra)

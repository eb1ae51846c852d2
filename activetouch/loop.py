"""The paper's full loop (section 3.3): collect -> train -> refresh beliefs -> evaluate -> checkpoint.

    config = LoopConfig(task="height", method="mpc", steps=100_000)
    run = Run.create(config, out_dir)          # or Run.resume(out_dir)
    run.train()                                 # writes out_dir/metrics.jsonl and checkpoints

One iteration:
1. collect one epoch: `batch` episodes of T steps with the current controller, a new random
   property per episode (`collect_mjx`: ONE compiled lax.scan of env + planner + filter over T;
   `collect_c`: jitted planner and filter between C-MuJoCo physics steps);
2. append the finite episodes (obs, actions, the beliefs estimated while acting, truth) to the
   replay buffer, count and drop the others (NaN rule);
3. `train.steps_per_epoch` truncated-BPTT Adam steps from stored beliefs (one compiled lax.scan);
4. every `refresh_every` iterations replay the filter over the buffer (activetouch.data);
5. every `eval_every` env steps: `eval_episodes` fresh episodes, MAE of the final estimate,
   the MAE curve over the episode and the NLL of the truth (one metrics.jsonl row);
6. an Orbax checkpoint of everything needed to continue bit for bit (activetouch.checkpoint).

Controllers (`method`) come from activetouch.controllers ("mpc", "random", "hand"), collection
from activetouch.collect, the replay buffer from activetouch.data, the evaluation metrics from
activetouch.metrics. Keys: every random draw of iteration i comes from fold_in(key(seed), i),
evaluation keys from the env-step count, so a resumed run draws exactly what an uninterrupted one
does.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from activetouch.checkpoint import RunCheckpointer, default_sharding, holds_checkpoint, restore_run
from activetouch.collect import Collector, Episodes, rest_observation
from activetouch.controllers import make_controller
from activetouch.data import Dataset, empty_buffer, refresh_beliefs, write_episodes
from activetouch.loop_config import LoopConfig
from activetouch.metrics import contact_rate, evaluate_episodes
from activetouch.models import init_params
from activetouch.render import EPISODE_PARAM_PREFIX
from activetouch.train import TrainState, init_train_state, mean_over_applied_steps, train_epoch


# ------------------------------------------------------------------------------------------------
# The run


@dataclass
class Counters:
    iteration: int = 0
    env_steps: int = 0
    cursor: int = 0  # episodes written to the buffer so far (FIFO position)
    collect_nan_episodes: int = 0
    evaluations: int = 0
    wall_s: float = 0.0


class Run:
    """A training run in `out_dir` (metrics.jsonl, checkpoints/, episodes/). `buffer` may be None
    for a run that only evaluates (`activetouch.evaluate`)."""

    def __init__(self, config: LoopConfig, out_dir: str, state: TrainState, buffer: Dataset, counters: Counters,
                 rest_obs: np.ndarray):
        if config.method == "td3":
            make_controller(config, None)  # raises the clear error
        self.config, self.out_dir = config, out_dir
        self.state, self.buffer, self.counters = state, buffer, counters
        self.rest_obs = np.asarray(rest_obs, np.float32)
        os.makedirs(out_dir, exist_ok=True)
        self.ckpt = RunCheckpointer(os.path.join(out_dir, "checkpoints"), max_to_keep=config.checkpoint_keep)
        self._collector = None
        self._eval_collector = None
        self._explore_collector = None
        self._mixed = None

    # -- construction -------------------------------------------------------------------------
    @staticmethod
    def create(config: LoopConfig, out_dir: str) -> "Run":
        config = config.resolved()
        params = init_params(jax.random.fold_in(jax.random.key(config.seed), -1 % 2**31), config.model)
        state = init_train_state(params, config.train)
        # Committed to the default device, as a resumed run's restored arrays are: a run and its
        # resume then compile the same programs (and hit the same compilation-cache entries).
        state, buffer = jax.device_put((state, empty_buffer(config)), default_sharding())
        return Run(config, out_dir, state, buffer, Counters(), rest_observation(config))

    @staticmethod
    def resume(out_dir: str, sharding=None) -> "Run":
        """Continues the run in out_dir; arrays go to `sharding` (default: the default device, e.g.
        the GPU that trains on; restoring to the CPU would silently train on the CPU)."""
        sharding = default_sharding() if sharding is None else sharding
        config, state, buffer, meta = restore_run(os.path.join(out_dir, "checkpoints"), sharding=sharding)
        run = Run(config, out_dir, state, buffer, Counters(**meta["counters"]), np.asarray(meta["rest_obs"]))
        run._truncate_metrics()
        return run

    @staticmethod
    def open(config: LoopConfig, out_dir: str) -> "Run":
        """Resumes the run in out_dir where it holds a checkpoint (ValueError if of another
        config), else starts `config` there afresh (clearing anything a run left before its
        first checkpoint)."""
        if holds_checkpoint(out_dir):
            run = Run.resume(out_dir)
            if run.config != config.resolved():
                run.close()
                raise ValueError(f"{out_dir} holds a run of another config; delete it to start again")
            return run
        shutil.rmtree(out_dir, ignore_errors=True)
        return Run.create(config, out_dir)

    @property
    def metrics_path(self) -> str:
        return os.path.join(self.out_dir, "metrics.jsonl")

    def _truncate_metrics(self):
        """Drops metrics rows written after the checkpoint we resume from (a kill in between)."""
        if not os.path.exists(self.metrics_path):
            return
        with open(self.metrics_path) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        keep = [r for r in rows if r["evaluation"] < self.counters.evaluations]
        with open(self.metrics_path, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in keep)

    # -- pieces -------------------------------------------------------------------------------
    @property
    def method_config(self) -> LoopConfig:
        """The config of the method's own training episodes: the planner's are twinned only with
        twin_planner_episodes."""
        cfg = self.config
        return dataclasses.replace(cfg, twins=cfg.twins and (cfg.method != "mpc" or cfg.twin_planner_episodes))

    @property
    def collector(self) -> Collector:
        if self._collector is None:
            self._collector = Collector(self.method_config, self.config.batch, self.rest_obs)
        return self._collector

    @property
    def explore_collector(self) -> Collector:
        """The exploring controller's (`explore_method`) collector for the first `explore_steps` of a
        planning run."""
        if self._explore_collector is None:
            method = self.config.explore_method
            self._explore_collector = Collector(dataclasses.replace(self.config, method=method), self.config.batch,
                                                self.rest_obs)
        return self._explore_collector

    @property
    def mixed_collectors(self) -> tuple[Collector, Collector]:
        """(planner, exploring controller) collectors of a planning run's later iterations: batch -
        explore_episodes and explore_episodes episodes (the planner's twinned only with
        twin_planner_episodes)."""
        if self._mixed is None:
            cfg, k = self.config, self.config.explore_episodes
            self._mixed = (Collector(self.method_config, cfg.batch - k, self.rest_obs),
                           Collector(dataclasses.replace(cfg, method=cfg.explore_method), k, self.rest_obs))
        return self._mixed

    def _collect(self, key) -> tuple[Episodes, str]:
        """This iteration's training episodes and which controller(s) collected them."""
        c, cfg = self.counters, self.config
        params = self.state.inference_params
        if cfg.method != "mpc" or (cfg.explore_episodes == 0 and c.env_steps >= cfg.explore_steps):
            return self.collector(params, key), cfg.method
        if c.env_steps < cfg.explore_steps:
            return self.explore_collector(params, key), cfg.explore_method
        planner, explorer = self.mixed_collectors
        return Episodes.concatenate([planner(params, key), explorer(params, jax.random.fold_in(key, 1))]), \
            f"mpc+{cfg.explore_method}"

    @property
    def eval_collector(self) -> Collector:
        if self._eval_collector is None:
            config = self.config.evaluation_config()
            if self.config.eval_episodes == self.config.batch and config == self.config:
                self._eval_collector = self.collector
            else:
                self._eval_collector = Collector(config, self.config.eval_episodes, self.rest_obs)
        return self._eval_collector

    def iteration_key(self, i: int):
        return jax.random.fold_in(jax.random.key(self.config.seed), i)

    def eval_key(self, env_steps: int):
        """Same evaluation properties for every method and seed-matched run at a given env step."""
        return jax.random.fold_in(jax.random.key(self.config.seed + 1_000_003), env_steps)

    def evaluate(self, save_episodes: bool = True) -> dict:
        """The evaluation protocol at the current counters; returns the metrics row."""
        with jax.default_matmul_precision(self.config.matmul_precision):
            return self._evaluate(save_episodes)

    def _evaluate(self, save_episodes: bool):
        c = self.counters
        episodes = self.eval_collector(self.state.inference_params, self.eval_key(c.env_steps))
        row, per_episode, (mean, std) = evaluate_episodes(self.state.inference_params, episodes)
        if save_episodes:
            d = os.path.join(self.out_dir, "episodes")
            os.makedirs(d, exist_ok=True)
            np.savez_compressed(os.path.join(d, f"eval_{c.env_steps:09d}.npz"), property_mean=mean, property_std=std,
                                truth=episodes.prop, tip=episodes.tip, qpos=episodes.qpos, actions=episodes.actions,
                                finite=per_episode["finite"], task=self.config.task, env_steps=c.env_steps,
                                **{EPISODE_PARAM_PREFIX + k: v for k, v in episodes.episode_params.items()})
        return row, per_episode

    def _due_for_eval(self, before: int, after: int) -> bool:
        e = self.config.eval_every
        return after // e > before // e or after >= self.config.steps

    def step(self) -> dict:
        """One iteration: collect, train, refresh; returns a dict of what happened (incl. the
        wall seconds of each phase)."""
        with jax.default_matmul_precision(self.config.matmul_precision):
            return self._step()

    def _step(self) -> dict:
        c, cfg = self.counters, self.config
        k_collect, k_train = jax.random.split(self.iteration_key(c.iteration))
        t0 = time.perf_counter()
        episodes, collected_by = self._collect(k_collect)
        t1 = time.perf_counter()
        nan_eps = int((~episodes.finite).sum())
        self.buffer, c.cursor, written = write_episodes(self.buffer, episodes, c.cursor)
        c.collect_nan_episodes += nan_eps
        filled = min(c.cursor, cfg.buffer_episodes)
        info = {"collect_nan_episodes": nan_eps, "collect_contact_rate": contact_rate(episodes),
                "collect_method": collected_by,
                "train_loss": None, "train_skipped": int(self.state.skipped)}
        if filled > 0:
            self.state, m = train_epoch(self.state, self.buffer, k_train, cfg.train.steps_per_epoch, jnp.int32(filled))
            info["train_loss"] = mean_over_applied_steps(m)["loss"]
            info["train_skipped"] = int(self.state.skipped)
        t2 = time.perf_counter()
        if info["train_skipped"] > cfg.train.max_skipped:
            raise FloatingPointError(
                f"{info['train_skipped']} train steps had a non-finite loss or gradient "
                f"(TrainConfig.max_skipped={cfg.train.max_skipped}); see {self.metrics_path}")
        if (c.iteration + 1) % cfg.refresh_every == 0 and filled > 0:
            self.buffer = jax.block_until_ready(
                refresh_beliefs(self.state.params, self.buffer, min(cfg.train.refresh_chunk, cfg.buffer_episodes)))
        info.update(collect_s=round(t1 - t0, 3), train_s=round(t2 - t1, 3),
                    refresh_s=round(time.perf_counter() - t2, 3))
        c.iteration += 1
        c.env_steps += cfg.steps_per_iteration
        return info

    def _write_row(self, row: dict, info: dict):
        c, cfg = self.counters, self.config
        full = {"env_steps": c.env_steps, "iteration": c.iteration, "evaluation": c.evaluations, **row,
                "task": cfg.task, "method": cfg.method, "seed": cfg.seed, "backend": cfg.backend,
                "collect_nan_episodes_total": c.collect_nan_episodes,
                "buffer_episodes": min(c.cursor, cfg.buffer_episodes), **info, "wall_s": round(c.wall_s, 3)}
        from activetouch.metrics import validate_row

        validate_row(full)
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(full) + "\n")
        c.evaluations += 1
        return full

    def save(self):
        c = self.counters
        # step() refreshes every `refresh_every` iterations; before any data the beliefs are zeros.
        derivable = c.cursor == 0 or c.iteration % self.config.refresh_every == 0
        self.ckpt.save(c.iteration, self.config, self.state, self.buffer,
                       {"counters": dataclasses.asdict(c), "rest_obs": self.rest_obs.tolist()},
                       beliefs_derivable=derivable)

    def train(self, progress: bool = True, on_row: Callable[[dict], None] | None = None,
              stop_after: int | None = None) -> list[dict]:
        """Runs (or continues) to config.steps. `stop_after`: return after that many iterations
        in this call (tests use it to stop between iterations). Returns the rows written."""
        from tqdm import tqdm

        c, cfg = self.counters, self.config
        rows = []
        bar = tqdm(total=cfg.iterations * cfg.steps_per_iteration, initial=c.env_steps, unit="step",
                   disable=not progress, dynamic_ncols=True)
        t0 = time.perf_counter()
        wall0 = c.wall_s
        if c.iteration == 0 and c.evaluations == 0 and cfg.eval_at_start:
            t_eval = time.perf_counter()
            row, _ = self.evaluate()
            c.wall_s = wall0 + time.perf_counter() - t0
            rows.append(self._write_row(row, {"collect_nan_episodes": 0, "collect_contact_rate": None,
                                              "train_loss": None, "train_skipped": 0,
                                              "eval_s": round(time.perf_counter() - t_eval, 3)}))
            if on_row:
                on_row(rows[-1])
            self.save()
        done_here = 0
        while c.iteration < cfg.iterations and (stop_after is None or done_here < stop_after):
            before = c.env_steps
            info = self.step()
            if self._due_for_eval(before, c.env_steps):
                t_eval = time.perf_counter()
                row, _ = self.evaluate()
                c.wall_s = wall0 + time.perf_counter() - t0
                rows.append(self._write_row(row, dict(info, eval_s=round(time.perf_counter() - t_eval, 3))))
                bar.set_postfix(mae=f"{row['mae']:.4g}" if row["mae"] is not None else "nan")
                if on_row:
                    on_row(rows[-1])
            c.wall_s = wall0 + time.perf_counter() - t0
            self.save()
            bar.update(c.env_steps - before)
            done_here += 1
        bar.close()
        self.ckpt.wait()
        return rows

    def close(self):
        collectors = (self._collector, self._eval_collector, self._explore_collector) + (self._mixed or ())
        for col in {id(x): x for x in collectors if x is not None}.values():
            col.close()
        self.ckpt.close()

"""Checkpoints (activetouch/checkpoint.py) and exact resume (activetouch/loop.py): a run stopped
between iterations and resumed (Run.open) writes the same metrics as an uninterrupted run with the same seed;
a CPU-written checkpoint restores with an explicit CPU sharding and evaluates."""

import dataclasses
import json

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from activetouch.checkpoint import cpu_sharding, restore_run
from activetouch.evaluate import evaluate_checkpoint, format_report
from activetouch.loop import Run
from activetouch.metrics import comparable
from activetouch.train import train_epoch
from tests.test_loop import TINY

# 3 iterations of 3 episodes x 10 steps; an evaluation every 30 env steps (after each iteration).
CONFIG = dataclasses.replace(TINY, steps=90, eval_at_start=False)


def _programs(run):
    """How many call signatures jit holds for the run's act, its filter and train_epoch (keyed on the
    arguments' shapes AND placements: a restored array placed unlike a fresh one compiles anew)."""
    compiled = run.collector._compiled
    return compiled.act._cache_size(), compiled.filter._cache_size(), train_epoch._cache_size()


def _rows(path):
    with open(path / "metrics.jsonl") as f:
        return [json.loads(line) for line in f]


def test_resume_after_a_stop_between_iterations_gives_identical_metrics(tmp_path):
    full = Run.create(CONFIG, str(tmp_path / "full"))
    full.train(progress=False)
    full_params = jax.tree.map(np.asarray, full.state.params.state)
    full.close()

    part = Run.create(CONFIG, str(tmp_path / "part"))
    part.train(progress=False, stop_after=1)  # "killed" after iteration 1's checkpoint
    programs = _programs(part)
    part.close()
    assert len(_rows(tmp_path / "part")) == 1
    # A row written after the last checkpoint (a kill between the metrics write and the save) is dropped.
    with open(tmp_path / "part" / "metrics.jsonl", "a") as f:
        f.write(json.dumps(dict(_rows(tmp_path / "part")[-1], evaluation=1, env_steps=60)) + "\n")
    with pytest.raises(ValueError, match="another config"):
        Run.open(dataclasses.replace(CONFIG, seed=CONFIG.seed + 1), str(tmp_path / "part"))
    resumed = Run.open(CONFIG, str(tmp_path / "part"))  # as the sweep and ablate.py open a run directory
    assert resumed.counters.iteration == 1 and resumed.counters.env_steps == 30
    resumed.train(progress=False)
    resumed_params = jax.tree.map(np.asarray, resumed.state.params.state)
    assert _programs(resumed) == programs  # the resume compiled nothing new
    resumed.close()

    a, b = _rows(tmp_path / "full"), _rows(tmp_path / "part")
    assert [r["env_steps"] for r in a] == [30, 60, 90]
    assert [comparable(r) for r in a] == [comparable(r) for r in b]
    jax.tree.map(np.testing.assert_array_equal, full_params, resumed_params)


def test_cpu_checkpoint_restores_with_an_explicit_cpu_sharding_and_evaluates(tmp_path):
    run = Run.create(dataclasses.replace(CONFIG, steps=30), str(tmp_path / "run"))
    rows = run.train(progress=False)
    saved = jax.tree.map(np.asarray, run.state)
    saved_buffer = jax.tree.map(np.asarray, run.buffer)
    run.close()
    config, state, buffer, meta = restore_run(str(tmp_path / "run" / "checkpoints"), sharding=cpu_sharding())
    assert config == run.config and meta["counters"]["env_steps"] == 30
    for leaf in jax.tree.leaves(state) + jax.tree.leaves(buffer):
        assert leaf.sharding.device_set == {jax.devices("cpu")[0]}
    jax.tree.map(np.testing.assert_array_equal, saved, jax.tree.map(np.asarray, state))
    # The refreshed beliefs were not written; the restore recomputes them bit for bit.
    assert meta["beliefs_saved"] is False
    jax.tree.map(np.testing.assert_array_equal, saved_buffer, jax.tree.map(np.asarray, buffer))
    row, per_episode = evaluate_checkpoint(str(tmp_path / "run"))
    # The same evaluation episodes as the run's own evaluation at that env step.
    assert row["mae"] == rows[-1]["mae"] and row["env_steps"] == 30
    report = format_report(row, per_episode)
    assert len(report.splitlines()) == 1 + CONFIG.eval_episodes + 1 and "MAE" in report


def test_beliefs_are_saved_only_when_not_derivable_from_the_weights(tmp_path):
    """refresh_every=2: after iteration 1 the buffer holds beliefs of the collecting filter (no
    refresh yet), so they are saved and restored as they were; after iteration 2 (refreshed) they
    are left out of the checkpoint and recomputed on restore."""
    config = dataclasses.replace(CONFIG, steps=60, refresh_every=2, checkpoint_keep=3)
    run = Run.create(config, str(tmp_path / "run"))
    run.train(progress=False, stop_after=1)
    after_one = jax.tree.map(np.asarray, run.buffer)
    run.train(progress=False)
    after_two = jax.tree.map(np.asarray, run.buffer)
    run.close()
    ckpts = tmp_path / "run" / "checkpoints"
    _, _, buffer1, meta1 = restore_run(str(ckpts), step=1)
    _, _, buffer2, meta2 = restore_run(str(ckpts), step=2)
    assert meta1["beliefs_saved"] is True and meta2["beliefs_saved"] is False
    jax.tree.map(np.testing.assert_array_equal, after_one, jax.tree.map(np.asarray, buffer1))
    jax.tree.map(np.testing.assert_array_equal, after_two, jax.tree.map(np.asarray, buffer2))
    reader = ocp.StandardCheckpointer()
    on_disk = {step: set(reader.metadata(str(ckpts / str(step) / "state")).item_metadata) for step in (1, 2)}
    assert on_disk == {1: {"train", "episodes", "beliefs", "key"}, 2: {"train", "episodes", "key"}}


_RESUME_ON_SECOND_DEVICE = """
import sys, jax
from activetouch.loop import Run
jax.config.update("jax_default_device", jax.devices()[1])
run = Run.resume(sys.argv[1])
devices = {d for leaf in jax.tree.leaves((run.state, run.buffer)) for d in leaf.sharding.device_set}
run.train(progress=False, stop_after=1)
trained = {d for leaf in jax.tree.leaves(run.state.params.state) for d in leaf.sharding.device_set}
run.close()
print("DEVICES", sorted(d.id for d in devices), sorted(d.id for d in trained))
"""


@pytest.mark.slow  # ~68 s on 2 cores: a second process with 2 host devices
def test_resume_places_the_run_on_the_default_device_not_the_first_cpu(tmp_path):
    """A resumed run must train where the process computes (e.g. the GPU), not on the CPU the
    evaluation restores to: with 2 host devices and the default device set to the second, every
    restored and trained array lives there."""
    import os
    import subprocess
    import sys

    run = Run.create(CONFIG, str(tmp_path / "run"))
    run.train(progress=False, stop_after=1)
    run.close()
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", _RESUME_ON_SECOND_DEVICE, str(tmp_path / "run")], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "DEVICES [1] [1]" in proc.stdout, proc.stdout[-500:]


def test_a_run_with_a_weight_average_checkpoints_it_and_evaluates_with_it(tmp_path):
    config = dataclasses.replace(CONFIG, train=dataclasses.replace(CONFIG.train, ema_decay=0.9))
    run = Run.create(config, str(tmp_path))
    run.train(progress=False, stop_after=1)
    average = jax.tree.map(np.asarray, run.state.average)
    row, _ = run.evaluate(save_episodes=False)
    run.close()
    _, state, _, _ = restore_run(str(tmp_path / "checkpoints"), with_buffer=False)
    jax.tree.map(np.testing.assert_array_equal, average, state.average)
    resumed = Run.resume(str(tmp_path))
    assert comparable(resumed.evaluate(save_episodes=False)[0]) == comparable(row)
    # The evaluation read the average, not the trained weights.
    resumed.state = resumed.state.replace(average=resumed.state.params)
    assert comparable(resumed.evaluate(save_episodes=False)[0]) != comparable(row)
    resumed.close()

"""`make sweep` (activetouch/sweep.py): the summary's verdicts, skipping finished combinations,
running the others one at a time or in worker processes, bad arguments refused before anything
compiles."""

import json
import os

import pytest

from activetouch import sweep


def _final(task, method, seed, mae, se, contact=0.5):
    return {"task": task, "method": method, "seed": seed, "mae": mae, "mae_se": se, "mae_std": se * 10,
            "episodes": 100, "eval_nan_episodes": 0, "contact_rate": contact, "final_sigma": 0.01,
            "env_steps": 16000, "wall_s": 100.0}


@pytest.mark.fast
def test_summary_gives_the_gap_to_random_in_standard_errors_and_the_ratio_to_hand():
    finals = [_final("height", "mpc", 0, 0.010, 0.001), _final("height", "random", 0, 0.014, 0.001),
              _final("height", "hand", 0, 0.005, 0.0005, contact=1.0)]
    assert sweep.gap_in_se(finals[0], finals[1]) == pytest.approx(0.004 / 2 ** 0.5 / 0.001)
    text = sweep.summary_markdown(finals)
    assert "### height" in text and "| mpc | 1 | 0.0100 |" in text and "| hand | 1 | 0.0050 |" in text
    assert "seed 0: mpc below random by +2.8 SE, mpc / hand = 2.00" in text
    assert "| 1.00 | 0 | 100 |" in text  # no non-finite episodes
    nan_run = dict(_final("height", "mpc", 1, 0.012, 0.001), eval_nan_episodes=3)
    assert "| 0.50 | 0, 3 | 100 |" in sweep.summary_markdown(finals + [nan_run])  # reported per seed
    # with per-episode rows (final.json since 2026-12-21) the verdict adds the paired gap
    truth = [0.1, 0.2, 0.3]
    finals[0].update(truth=truth, estimate=[0.11, 0.2, 0.31])  # |e| 0.01, 0, 0.01
    finals[1].update(truth=truth, estimate=[0.12, 0.21, 0.34])  # |e| 0.02, 0.01, 0.04
    # d = 0.01, 0.01, 0.03: mean 0.0167, SE 0.0067 -> +2.5
    assert "mpc below random by +2.8 SE (paired over the episodes: +2.5 SE)" in sweep.summary_markdown(finals)
    # zero spread: an exact gap is +-inf standard errors, no gap is 0, never a ZeroDivisionError
    exact_truth = [0.5, 0.25, 0.75]  # binary fractions: d = 0.125 in every episode, exactly
    finals[0].update(truth=exact_truth, estimate=exact_truth)
    finals[1].update(truth=exact_truth, estimate=[0.625, 0.375, 0.875])
    assert "(paired over the episodes: +inf SE)" in sweep.summary_markdown(finals)
    exact = dict(finals[0], mae_se=0.0)
    assert sweep.gap_in_se(exact, dict(exact, mae=0.012)) == float("inf")
    assert sweep.gap_in_se(exact, dict(exact, mae=0.008)) == float("-inf") and sweep.gap_in_se(exact, exact) == 0.0


# README "The demo": these overrides of demo_config give the demo's config before 2026-12-23
WALK_DEMO_OVERRIDES = ["steps=16000", "eval_every=1600", "train.ema_decay=0", "model.obs_std_floor=0.05",
                       "plan.candidates=walk", "explore_steps=0", "explore_episodes=0", "train.steps_per_epoch=100",
                       "train.loss.alpha=0.1"]


@pytest.mark.fast
@pytest.mark.parametrize("method", ["mpc", "random"])
def test_the_demo_is_the_sweeps_height_config_with_the_average_and_floor_and_the_readmes_overrides_give_the_one_before(
        method):
    import dataclasses

    from activetouch.loop_config import apply_overrides
    from activetouch.presets import DEMO_OBS_STD_FLOOR, DEMO_STEPS, cpu_config, demo_config, walk_demo_config

    demo, sweep_height = demo_config(method, 3), cpu_config("height", method, 3)
    assert demo.steps == DEMO_STEPS <= sweep_height.steps and demo.train.ema_decay == 0.999
    assert demo.model.obs_std_floor == DEMO_OBS_STD_FLOOR != sweep_height.model.obs_std_floor
    assert dataclasses.replace(demo, steps=sweep_height.steps, eval_every=sweep_height.eval_every,
                               model=dataclasses.replace(demo.model, obs_std_floor=sweep_height.model.obs_std_floor),
                               train=dataclasses.replace(demo.train, ema_decay=0.0)) == sweep_height
    # the demo of 2026-12-23 (the average, the sweep's floor)
    assert apply_overrides(demo, ["model.obs_std_floor=0.05"]).model == sweep_height.model
    assert apply_overrides(demo, WALK_DEMO_OVERRIDES) == walk_demo_config(method, 3)
    assert walk_demo_config(method, 3).plan.candidates == "walk"


@pytest.mark.fast
def test_demo_verdict_line_gives_the_unpaired_and_the_paired_gap():
    from activetouch.demo import _final_line

    truth = [0.1, 0.2, 0.3]
    mpc = dict(_final("height", "mpc", 0, 0.010, 0.001), truth=truth, estimate=[0.11, 0.2, 0.31])
    rnd = dict(_final("height", "random", 0, 0.014, 0.001), truth=truth, estimate=[0.12, 0.21, 0.34])
    line = _final_line({"mpc": mpc, "random": rnd})
    assert "mpc 0.0100 +- 0.0010 m, random + estimator 0.0140 +- 0.0010 m" in line
    assert "mpc is below random (+2.8 standard errors; paired over the episodes: +2.5)" in line
    line = _final_line({"mpc": dict(rnd, mae=0.02), "random": dict(mpc, eval_nan_episodes=2)})
    assert "NOT below random (-7.1 standard errors; paired over the episodes: -2.5); 2 non-finite episodes left out" in line


def test_a_finished_combination_is_skipped(tmp_path):
    d = tmp_path / "height" / "mpc" / "seed0"
    d.mkdir(parents=True)
    (d / "final.json").write_text(json.dumps(_final("height", "mpc", 0, 0.01, 0.001)))
    row = sweep.run_one("height", "mpc", 0, str(tmp_path), str(tmp_path / "runs"))
    assert row["mae"] == 0.01 and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("argv,message", [(["--tasks", "cube"], "task 'cube'"),
                                          (["--methods", "greedy"], "method 'greedy'"),
                                          (["--jobs", "0"], "--jobs must be >= 1, got 0")])
@pytest.mark.fast
def test_bad_arguments_fail_in_one_line_before_compiling(argv, message):
    with pytest.raises(ValueError, match=message):
        sweep.main(argv + ["--out", "/nonexistent/x"])


def fake_run_one(task, method, seed, out, runs, final_episodes=100, steps=None, progress=True):
    """Stands in for sweep.run_one in a worker process: writes the combination's final.json
    (mae = seed / 100), or fails for seed 13."""
    if seed == 13:
        raise FloatingPointError("no finite MAE")
    row = _final(task, method, seed, seed / 100, 0.001)
    d = sweep.combination_dir(out, task, method, seed)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "final.json"), "w") as f:
        json.dump(dict(row, pid=os.getpid()), f)
    return row


@pytest.mark.parametrize("jobs", [1, 2])
@pytest.mark.fast
def test_jobs_run_every_unfinished_combination_and_report_a_failed_one(tmp_path, capsys, jobs):
    out = str(tmp_path)
    fake_run_one("height", "mpc", 0, out, "")  # finished before: skipped
    combos = [("height", "mpc", 0), ("height", "random", 1), ("height", "hand", 2), ("mass", "mpc", 13)]
    failed = sweep.run_combinations(combos, out, str(tmp_path / "runs"), jobs=jobs, runner=fake_run_one)
    assert failed == ["mass mpc seed 13"]
    text = capsys.readouterr().out
    assert "height mpc seed 0 (done, skipped)" in text and "mass mpc seed 13 FAILED: FloatingPointError" in text
    finals = {(r["task"], r["method"], r["seed"]): r for r in sweep._load_finals(out)}
    assert sorted(finals) == sorted(combos[:3])
    pids = {finals[c]["pid"] for c in combos[1:3]}
    assert (os.getpid() not in pids) if jobs > 1 else (pids == {os.getpid()})

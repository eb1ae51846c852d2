"""experiments/free_space_sigma.py: a run's estimator filtering a still finger, random waypoints
and the hand policy, with the final sigma against the prior's."""

import os
import sys

import jax
import numpy as np
import pytest

from activetouch.collect import Collector
from activetouch.loop import Run
from tests.test_loop import TINY

_EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
sys.path.insert(0, _EXPERIMENTS)
import free_space_sigma  # noqa: E402

sys.path.remove(_EXPERIMENTS)


def test_a_still_finger_executes_zero_actions_and_stays_put(tmp_path):
    run = Run.create(TINY, str(tmp_path / "run"))
    collector = Collector(run.config, 2, run.rest_obs, free_space_sigma.still_controller())
    try:
        episodes = collector(run.state.inference_params, jax.random.key(0))
    finally:
        collector.close()
        run.close()
    # executed actions: the robot's safety box may nudge a zero action by a rounding error
    assert episodes.actions.shape == (2, TINY.episode_steps, 3) and np.abs(episodes.actions).max() < 1e-6
    assert np.abs(episodes.tip - episodes.tip[:, :1]).max() < 0.01  # m: the servo holds the start pose
    assert not episodes.informative.any()


def test_rows_carry_the_prior_sigma_and_the_same_properties_for_every_motion(tmp_path):
    run = Run.create(TINY, str(tmp_path / "run"))
    try:
        rows = {m: dict(free_space_sigma.motion_rows(run, m, 3, 5))[m] for m in free_space_sigma.MOTIONS}
    finally:
        run.close()
    priors = {r["prior_sigma"] for r in rows.values()}
    assert len(priors) == 1 and priors.pop() > 0  # the same prior before the first observation
    assert rows["still"]["truth"] == rows["random"]["truth"] == rows["hand"]["truth"]
    assert rows["still"]["contact_rate"] == 0.0
    assert np.isnan(rows["still"]["nats_force"]) and rows["still"]["nats_free"] >= 0  # it never feels a force
    assert 0.0 <= rows["still"]["predicted_force_where_none"] <= 1.0  # a share, not NaN: every still step is free
    line = free_space_sigma.markdown_row("run", "still", rows["still"])
    assert line.startswith("| run | still | ") and line.count("|") == 11
    assert line.split("|")[-3].strip() == "-"  # nats with force: a still finger has no such step


def test_update_information_is_the_log_ratio_of_the_property_variances_and_splits_by_force():
    cov = np.zeros((1, 3, 2, 2))
    cov[0, :, -1, -1] = [1.0, 0.25, 0.25]
    info = free_space_sigma.update_information(cov, property_eps=0.0)
    np.testing.assert_allclose(info, [[0.5 * np.log(4.0), 0.0]])
    split = free_space_sigma.information_split(info, np.array([[True, False]]))
    assert split == pytest.approx({"nats_free": 0.5 * np.log(4.0), "nats_force": 0.0})
    assert np.isnan(free_space_sigma.information_split(info, np.ones((1, 2), bool))["nats_force"])


def test_random_episodes_split_by_the_informative_contact():
    mean = np.array([[0.5, 0.2], [0.5, 0.6], [0.5, 0.3], [0.5, 0.9]])  # property estimate after each step
    std = np.array([[0.3, 0.05], [0.3, 0.2], [0.3, 0.1], [0.3, 0.4]])
    truth = np.array([0.25, 0.5, 0.3, 0.5])
    touched, untouched = free_space_sigma.contact_parts(mean, std, truth, np.array([True, False, True, False]))
    assert touched[0] == "random, informative contact" and touched[2].tolist() == [True, False, True, False]
    assert touched[1]["mae"] == pytest.approx(0.025) and touched[1]["final_sigma"] == pytest.approx(0.075)
    assert untouched[1]["mae"] == pytest.approx(0.25) and untouched[1]["contact_rate"] == 0.0
    assert free_space_sigma.contact_parts(mean, std, truth, np.ones(4, bool)) == []
    assert free_space_sigma.contact_parts(mean, std, truth, None) == []


def test_a_directory_without_checkpoints_is_refused_before_any_run_is_evaluated(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "unsaved" / "checkpoints").mkdir(parents=True)  # a run killed before its first checkpoint
    for name in ("empty", "unsaved"):
        with pytest.raises(SystemExit):
            free_space_sigma.main([str(tmp_path / name)])
        assert f"{tmp_path / name} holds no checkpoints" in capsys.readouterr().err


def test_predicted_force_where_none_counts_free_steps_whose_filtered_mean_predicts_a_force():
    from activetouch import models
    from activetouch.config import ModelConfig
    from activetouch.features import force_change_n

    params = models.init_params(jax.random.key(0), ModelConfig(latent_dim=4, hidden_dim=8, n_layers=2))
    low, high = np.zeros(4, np.float32), np.array([0.5, -1.0, 0.3, 0.8], np.float32)
    force = [float(force_change_n(models.observe(params, x))) for x in (low, high)]
    assert force[0] < force[1]
    threshold = 0.5 * (force[0] + force[1])  # `high` predicts a force, `low` none
    # One episode of 4 steps; mean[:, t + 1] is the belief after step t's reading.
    mean = np.zeros((1, 5, 5), np.float32)
    mean[0, 0, :4] = low  # the prior
    mean[0, 1:, :4] = [high, low, low, low]  # after steps 0..3
    free = np.array([[True, False, True, True]])
    # Free steps 0, 2, 3: a force predicted after step 0 alone (read against the belief before
    # each step, mean[:, :-1], it would be none; ignoring the mask, 1 of 4).
    assert free_space_sigma.predicted_force_where_none(params, mean, free, threshold) == pytest.approx(1 / 3)
    assert free_space_sigma.predicted_force_where_none(params, mean, np.ones_like(free), threshold) == 0.25
    assert np.isnan(free_space_sigma.predicted_force_where_none(params, mean, np.zeros_like(free), threshold))

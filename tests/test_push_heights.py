"""experiments/push_heights.py and toppling.pushes: the heights at which the finger pushed the
object below and above the threshold, from an episode's tip path and object poses."""

import os
import sys
from types import SimpleNamespace

import numpy as np
import pytest

import envs_mjx
from envs_mjx.tasks.base import joint_qpos_slice
from envs_mjx.tasks.toppling import FREE_JOINT

_EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
sys.path.insert(0, _EXPERIMENTS)
import push_heights  # noqa: E402

sys.path.remove(_EXPERIMENTS)


@pytest.mark.fast
def test_pushes_below_and_above_the_threshold_and_a_tip():
    env = envs_mjx.make("toppling", backend="c", batch=1)
    try:
        model = env.world.model
    finally:
        env.close()
    T, free = 4, joint_qpos_slice(model, FREE_JOINT)
    qpos = np.tile(model.qpos0, (2, T + 1, 1))
    tip = np.zeros((2, T + 1, 3))
    tip[:, 1:, 2] = [0.03, 0.05, 0.07, 0.09]  # the tip's height at the end of steps 0-3, m
    qpos[0, 2:, free.start] += 0.005  # episode 0: the object slides 5 mm in step 1 (tip at 0.05) ...
    qpos[0, 4:, free.start] += 0.005  # ... and again in step 3 (tip at 0.09)
    qpos[1, 3:, free.start + 3:free.start + 7] = [np.cos(0.3), np.sin(0.3), 0, 0]  # episode 1: tilts 34 deg
    collected = SimpleNamespace(tip=tip, qpos=qpos, prop=np.array([0.06, 0.06]))
    p = push_heights.episode_pushes(collected, model)
    assert p["tipped"].tolist() == [False, True]
    assert p["steps"].tolist() == [2, 0]
    assert p["below"][0] == pytest.approx(0.05) and p["above"][0] == pytest.approx(0.09)
    assert np.isnan(p["below"][1]) and np.isnan(p["above"][1])
    # four episodes, each quartile one of them: the first is episode 0 with a true h* of 0.05
    rows = push_heights.quartile_rows("mpc seed 0", np.array([0.05, 0.06, 0.07, 0.08]),
                                      np.array([0.05, 0.07, 0.07, 0.08]),
                                      {k: np.concatenate([v, v]) for k, v in p.items()})
    assert rows[0] == "| mpc seed 0 | 0.050-0.057 | 0.0000 | 0% | 100% / 100% | 0 | 40 | 2 |"


@pytest.mark.fast
def test_a_run_without_checkpoints_is_refused_before_any_run_is_evaluated(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        push_heights.main([str(tmp_path / "empty"), str(tmp_path / "missing")])
    assert f"{tmp_path / 'empty'} holds no checkpoints" in capsys.readouterr().err

"""experiments/property_information.py: the sliding-force read-out of pushing episodes."""

import os
import sys
import types

import numpy as np
import pytest

_EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
sys.path.insert(0, _EXPERIMENTS)
import property_information  # noqa: E402

sys.path.remove(_EXPERIMENTS)


def _episodes(force_n, speed_m):
    """One episode per row: horizontal force f[B, T] (N, along x) and tip speed f[B, T] (m/step, x)."""
    force_n, speed_m = np.asarray(force_n, np.float64), np.asarray(speed_m, np.float64)
    obs = np.zeros(force_n.shape + (13,), np.float32)
    obs[..., 7] = np.arcsinh(force_n / 5.0)  # the collector's feature map, 5 N per unit
    tip = np.zeros((force_n.shape[0], force_n.shape[1] + 1, 3), np.float32)
    tip[:, 1:, 0] = np.cumsum(speed_m, axis=1)
    return types.SimpleNamespace(obs=obs, tip=tip)


@pytest.mark.fast
def test_sliding_force_reads_the_push_and_ignores_still_contact():
    T = 20
    push = np.r_[np.zeros(5), np.full(10, 7.0), np.zeros(5)]
    moving = np.r_[np.zeros(5), np.full(10, 0.002), np.zeros(5)]
    ep = _episodes([push, push, np.zeros(T)], [moving, np.zeros(T), moving])
    out = property_information.sliding_force(ep)
    np.testing.assert_allclose(out[0], [7.0, 49.0, 1.0], rtol=1e-5)  # pushed while moving
    np.testing.assert_array_equal(out[1:], 0.0)  # pressed without moving; moved without force


@pytest.mark.fast
def test_true_sliding_force_reads_the_steps_the_cube_moves():
    T = 20
    push = np.r_[np.zeros(5), np.full(10, 7.0), np.full(5, 3.0)]  # 3 N after the cube stops
    ep = _episodes([push, push], [np.zeros(T), np.zeros(T)])  # the tip's speed plays no part
    cube_x = np.zeros((2, T + 1))
    cube_x[0, 6:16] = np.cumsum(np.full(10, 0.002))  # cube 0 slides 2 mm per step for 10 steps
    cube_x[0, 16:] = cube_x[0, 15]
    cube_x[1, 1:] = np.cumsum(np.full(T, 0.0005))  # cube 1 creeps 0.5 mm per step: not sliding
    ep.qpos = np.zeros((2, T + 1, 14), np.float32)
    ep.qpos[..., 7] = cube_x
    out = property_information.true_sliding_force(ep, slice(7, 14))
    np.testing.assert_allclose(out[0], [7.0, 49.0, 1.0], rtol=1e-5)
    np.testing.assert_array_equal(out[1], 0.0)


def test_cube_qpos_finds_the_cube_of_pushing_tasks_only():
    from activetouch.presets import cpu_config

    assert property_information.cube_qpos(cpu_config("mass", "hand", 0)) == slice(7, 14)
    assert property_information.cube_qpos(cpu_config("height", "hand", 0)) is None

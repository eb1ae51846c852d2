"""Figures (activetouch/plots.py): the seed band statistics and that the PNGs are written."""

import json

import numpy as np
import pytest

from activetouch import plots


def _write_run(path, seed, maes, method="mpc", task="height", contact=None):
    path.mkdir(parents=True)
    with open(path / "metrics.jsonl", "w") as f:
        for i, m in enumerate(maes):
            f.write(json.dumps(dict(env_steps=100 * i, mae=m, mae_std=0.0, wall_s=1.0, task=task, method=method,
                                    seed=seed, contact_rate=None if contact is None else contact[i])) + "\n")
    return str(path)


@pytest.mark.fast
def test_mae_bands_are_mean_min_max_over_seeds_and_skip_missing_maes(tmp_path):
    a = _write_run(tmp_path / "a", 0, [0.05, 0.03, 0.01])
    b = _write_run(tmp_path / "b", 1, [0.07, None, 0.02])
    c = _write_run(tmp_path / "c", 0, [0.04, 0.04, 0.04], method="random")
    bands = plots.mae_bands([plots.read_metrics(d) for d in (a, b, c)])
    steps, mean, low, high, n = bands[("height", "mpc")]
    np.testing.assert_array_equal(steps, [0, 100, 200])
    np.testing.assert_allclose(mean, [0.06, 0.03, 0.015])
    np.testing.assert_allclose(low, [0.05, 0.03, 0.01])
    np.testing.assert_allclose(high, [0.07, 0.03, 0.02])
    assert n == 2 and bands[("height", "random")][4] == 1


def test_figures_are_written_as_png(tmp_path):
    a = _write_run(tmp_path / "a", 0, [0.05, 0.03])
    b = _write_run(tmp_path / "b", 0, [0.5, 0.3], task="mass")
    out = plots.plot_mae_curves([a, b], str(tmp_path / "fig" / "mae.png"))
    c = _write_run(tmp_path / "c", 1, [0.05, 0.03], contact=[0.0, 0.5])
    both = plots.plot_mae_curves([a, c], str(tmp_path / "fig" / "both.png"), ("mae", "contact_rate", "final_sigma"))
    bands = plots.metric_bands([plots.read_metrics(c)], "contact_rate")
    np.testing.assert_allclose(bands[("height", "mpc")][1], [0.0, 0.5])
    with pytest.raises(ValueError, match="unknown metric"):
        plots.plot_mae_curves([a], str(tmp_path / "x.png"), ("mea",))
    T = 6
    (tmp_path / "a" / "episodes").mkdir()
    np.savez(tmp_path / "a" / "episodes" / "eval_000000100.npz", property_mean=np.full((2, T + 1), 0.08),
             property_std=np.full((2, T + 1), 0.01), truth=np.array([0.1, 0.05]), tip=np.zeros((2, T + 1, 3)),
             task="height", env_steps=100)
    npz = plots.latest_episode_file(a)
    ep = plots.plot_episode_belief(npz, str(tmp_path / "episode.png"))
    two = plots.plot_episode_belief([npz, npz], str(tmp_path / "two.png"), episode=1, labels=["mpc", "random"])
    for path in (out, both, ep, two):
        with open(path, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="episode 2: .* holds 2 episodes"):
        plots.plot_episode_belief(npz, str(tmp_path / "x.png"), episode=2)
    with pytest.raises(ValueError, match="labels: 1 names for 2"):
        plots.plot_episode_belief([npz, npz], str(tmp_path / "x.png"), labels=["mpc"])

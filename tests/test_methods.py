"""Every method of `activetouch train` on the height task with a small CPU budget, and their
curves in one `activetouch plot` figure (issue 6). Heavy (MJX compile for td3): `make test-slow`."""

import json
import os

import pytest

from activetouch import cli, plots
from tests.test_cli import TINY_ARGS

TD3_TINY = ["--config", "num_envs=4", "--config", "hidden=(32, 32)", "--config", "batch_size=32",
            "--config", "buffer_capacity=4000", "--config", "warmup_steps=200", "--config", "updates_per_iteration=1",
            "--config", "eval_every=400", "--config", "eval_episodes=2"]


def _train(args):
    with pytest.raises(SystemExit) as e:
        cli.main(["train", "--no-progress"] + args)
    assert e.value.code == 0


@pytest.mark.slow
def test_every_method_trains_on_height_and_plots_in_one_figure(tmp_path):
    dirs = {}
    loop_args = [a for a in TINY_ARGS if a not in ("--method", "random", "--no-progress")]
    for method in ("mpc", "hand", "random"):
        dirs[method] = str(tmp_path / method)
        _train(["--method", method, "--out", dirs[method], "--steps", "60"] + loop_args)
    dirs["td3"] = str(tmp_path / "td3")
    _train(["--method", "td3", "--task", "height", "--seed", "3", "--out", dirs["td3"], "--steps", "400"] + TD3_TINY)
    for method, d in dirs.items():
        with open(os.path.join(d, "metrics.jsonl")) as f:
            rows = [json.loads(line) for line in f]
        assert rows and all(r["method"] == method and r["task"] == "height" for r in rows), method
        assert rows[-1]["mae"] is not None and rows[-1]["mae"] >= 0, method
    out = tmp_path / "methods.png"
    with pytest.raises(SystemExit) as e:
        cli.main(["plot", *dirs.values(), "--out", str(out), "--no-render"])
    assert e.value.code == 0 and out.exists()
    bands = plots.mae_bands([plots.read_metrics(d) for d in dirs.values()])  # what the figure draws
    assert set(bands) == {("height", m) for m in dirs}

"""The controller interface (activetouch.controllers): a new controller is one factory in
CONTROLLERS, and the loop collects, trains and evaluates with it unchanged."""

import dataclasses
import json

import jax.numpy as jnp

from activetouch import controllers
from activetouch.controllers import Controller
from activetouch.loop import Run
from tests.test_loop import TINY


def still_controller(config, task) -> Controller:
    """Commands no motion; counts its steps in its carry f32[1]."""
    return Controller(lambda batch: jnp.zeros((batch, 1), jnp.float32),
                      lambda params, belief, obs_input, carry, key: (jnp.zeros(3, jnp.float32), carry + 1))


def test_a_new_controller_runs_through_the_loop(tmp_path):
    controllers.CONTROLLERS["still"] = still_controller
    try:
        run = Run.create(dataclasses.replace(TINY, method="still", steps=30, eval_every=30), str(tmp_path))
        episodes = run.collector(run.state.params, run.iteration_key(0))
        rows = run.train(progress=False)
        run.close()
    finally:
        controllers.CONTROLLERS.pop("still")
    assert abs(episodes.tip - episodes.tip[:, :1]).max() < 0.01  # the finger stayed where it started
    assert abs(episodes.actions).max() < 1e-6  # what the robot executed: clip(tip + 0) - tip
    with open(tmp_path / "metrics.jsonl") as f:
        assert [json.loads(line)["method"] for line in f] == ["still", "still"]
    assert rows[-1]["contact_rate"] == 0.0

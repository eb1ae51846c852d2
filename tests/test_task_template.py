"""The template task (`envs_mjx/tasks/_template.py`): its physics, and that a copy of it, registered
with one line, trains through `activetouch train` with no other edit."""

import json
import os
import shutil
import sys

import jax
import numpy as np
import pytest

import envs_mjx.registry as registry
from activetouch import cli
from envs_mjx.tasks import base
from envs_mjx.tasks.base import FINGER_RADIUS_M
from tests.test_cli import TINY_ARGS


@pytest.fixture
def wall_registered(tmp_path):
    """A copy of the template as a module of its own, registered as `wall` (the registry line)."""
    shutil.copy(os.path.join(os.path.dirname(base.__file__), "_template.py"), tmp_path / "my_wall_task.py")
    sys.path.insert(0, str(tmp_path))
    base.register_task("wall", "my_wall_task:WallTask")
    yield
    base.TASKS.pop("wall")
    sys.path.remove(str(tmp_path))
    sys.modules.pop("my_wall_task", None)


def test_the_wall_stops_the_hand_policy_at_the_property(wall_registered):
    env = registry.make("wall", backend="c", batch=6)
    env.reset(jax.random.key(0))
    for _ in range(env.world.episode_steps):
        env.step(env.policy())
    assert np.ptp(env.prop) > 0.03
    np.testing.assert_allclose(env.tip_pos[:, 0] + FINGER_RADIUS_M, env.prop, atol=0.003)


def test_a_copy_of_the_template_trains_with_one_registry_line(wall_registered, tmp_path):
    out = str(tmp_path / "run")
    with pytest.raises(SystemExit) as e:
        cli.main(["train", "--out", out, "--steps", "30"] + TINY_ARGS + ["--task", "wall", "--method", "mpc"])
    assert e.value.code == 0
    with open(os.path.join(out, "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f]
    assert [r["env_steps"] for r in rows] == [0, 30] and np.isfinite(rows[-1]["mae"])
    assert rows[-1]["contact_rate"] is not None


@pytest.mark.fast
def test_a_task_must_define_its_object_and_policy():
    class NoPolicy(base.Task):
        name, property_name = "nopolicy", "x_m"

        def mjcf_worldbody(self):
            return ""

    with pytest.raises(TypeError, match="abstract"):
        NoPolicy()


@pytest.mark.fast
def test_a_bad_registry_entry_is_one_line():
    base.register_task("ghost", "no_such_module_here:Ghost")
    try:
        with pytest.raises(ValueError, match="ghost.*does not exist"):
            base.get_task_class("ghost")
    finally:
        base.TASKS.pop("ghost")
    with pytest.raises(TypeError, match="Task subclass"):
        base.register_task("bad", object)

"""demo_rollout: one hand-engineered episode per task on the CPU, summarised."""

import pytest

from envs_mjx.demo import demo_rollout


@pytest.mark.parametrize("task,lo,hi", [("mass", 1.0, 2.0), ("height", 0.01, 0.15), ("height_real", 0.27, 0.34)])
def test_demo_rollout_touches_the_object(task, lo, hi):
    out = demo_rollout(task, seed=0)
    assert lo <= out["property"] <= hi and out["obs_finite"] and out["steps"] == 50
    assert out["first_contact_step"] is not None  # the policy does reach the object
    assert len(out["force_n"]["mean"]) == 3 and len(out["joint_range_rad"]) == 7


def test_demo_rejects_unknown_backend():
    with pytest.raises(ValueError, match="valid choices"):
        demo_rollout("mass", backend="gpu")

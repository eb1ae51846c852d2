"""Task.informative_contact (the behaviour metric of evaluation rows): true on the hand-engineered
policy's episodes (the touch that reveals the property), false when the finger stays still."""

import jax
import numpy as np
import pytest

import envs_mjx


def _episodes(task: str, controller: str, batch: int = 4):
    env = envs_mjx.make(task, backend="c", batch=batch, nthread=1)
    nq = env.world.model.nq
    env.reset(jax.random.key(5))
    tips, qpos = [env.tip_pos.copy()], [env.state[:, 1:1 + nq].copy()]
    for _ in range(env.world.episode_steps):
        env.step(env.policy() if controller == "hand" else np.zeros((batch, 3)))
        tips.append(env.tip_pos.copy())
        qpos.append(env.state[:, 1:1 + nq].copy())
    hits = env.task.informative_contact(env.world.model, np.stack(tips, 1), np.stack(qpos, 1), env.prop,
                                        env.episode_params)
    env.close()
    return hits


@pytest.mark.parametrize("task", ["height", "mass", "toppling"])
def test_hand_policy_makes_the_informative_contact_and_stillness_does_not(task):
    hand, still = _episodes(task, "hand"), _episodes(task, "still")
    assert hand.dtype == bool and hand.shape == (4,)
    assert hand.all(), hand
    assert not still.any(), still


@pytest.mark.fast
def test_summarise_judges_the_last_estimate_and_counts_nan_episodes_apart():
    """metrics.summarise (every method's evaluation): the last column is the estimate judged; an
    episode with any non-finite estimate or sigma, or flagged non-finite, is counted, not averaged;
    the contact rate and the 2-sigma coverage are over the finite episodes; TD3's evaluation_row is
    the same summary."""
    from activetouch.baselines.td3 import evaluation_row
    from activetouch.metrics import summarise

    est = np.array([[0.5, 0.3, 0.2], [0.5, 0.6, 0.7], [0.5, np.nan, 0.4], [0.5, 0.5, 0.5]])  # [N=4, T+1=3]
    sig = np.full_like(est, 0.1)
    truth = np.array([0.25, 0.6, 0.4, 0.1])
    row, per = summarise(est, sig, truth, finite=np.array([True, True, True, False]),
                         informative=np.array([True, False, True, True]))
    assert row["eval_nan_episodes"] == 2 and per["finite"].tolist() == [True, True, False, False]
    assert row["mae"] == pytest.approx(0.075) and row["mae_std"] == pytest.approx(0.025)
    np.testing.assert_allclose(row["mae_curve"], [0.175, 0.025, 0.075])
    assert row["contact_rate"] == 0.5 and row["final_sigma"] == pytest.approx(0.1)
    assert row["coverage_2sigma"] == 1.0  # final errors 0.05 and 0.1 against 2 sigma = 0.2
    wide = summarise(est[:2], np.full_like(est[:2], 0.04), truth[:2])[0]
    assert wide["coverage_2sigma"] == 0.5  # 0.05 <= 0.08 is covered, 0.1 is not
    td3 = evaluation_row(dict(prop=truth[:3], mu=est[:3].T, sigma=sig[:3].T))
    assert td3["mae"] == pytest.approx(0.075) and td3["episodes"] == 3 and len(td3["mae_curve"]) == 3
    assert summarise(est[2:3], sig[2:3], truth[2:3])[0]["mae"] is None  # none finite: None, not NaN

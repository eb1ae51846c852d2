"""Baselines of the paper (section 3.4): TD3 with an action augmented by a property prediction.

    from activetouch.baselines import TD3Config, run_td3
    rows = run_td3("height", steps=100_000, seed=0, out_dir="runs/td3", config=TD3Config())
"""

from activetouch.baselines.td3 import (TD3, TOY_TASK, TD3Config, TD3State, evaluation_row, make_env, run_td3,
                                    run_td3_seeds)

__all__ = ["TD3", "TD3Config", "TD3State", "TOY_TASK", "evaluation_row", "make_env", "run_td3", "run_td3_seeds"]

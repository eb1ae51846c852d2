"""experiments/planner_variants.py: a trained run's final evaluation again, per planner variant,
with its gain paired over the same episodes (demo.paired_gap)."""

import dataclasses
import json
import os
import sys

import numpy as np
import pytest

from activetouch.demo import paired_gap
from activetouch.loop import Run
from tests.test_loop import TINY

_EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments")
sys.path.insert(0, _EXPERIMENTS)
import planner_variants  # noqa: E402

sys.path.remove(_EXPERIMENTS)


@pytest.mark.slow  # about 5 min on 2 busy cores: a tiny run is trained, then evaluated twice
def test_variant_rows_carry_the_paired_gain_over_the_same_episodes(tmp_path, capsys):
    config = dataclasses.replace(TINY, steps=30, eval_at_start=False,
                                 train=dataclasses.replace(TINY.train, ema_decay=0.5))
    run = Run.create(config, str(tmp_path / "run"))
    run.train(progress=False)
    run.close()
    with pytest.raises(SystemExit):  # a bad override fails before anything is collected
        planner_variants.main([str(tmp_path / "run"), "--variant", "plan.no_such_field=1"])
    capsys.readouterr()
    planner_variants.main([str(tmp_path / "run"), "--variant", "plan.num_candidates=2", "--episodes", "4",
                           "--trained-weights"])
    reference, variant, trained = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert reference["overrides"] == [] and variant["overrides"] == ["plan.num_candidates=2"]
    assert [r["weights"] for r in (reference, variant, trained)] == ["inference", "inference", "trained"]
    assert reference["truth"] == variant["truth"] == trained["truth"] and len(variant["truth"]) == 4
    assert trained["overrides"] == [] and trained["estimate"] != reference["estimate"]
    assert (reference["paired_gain"], reference["paired_gain_se"]) == (0.0, 0.0)
    err = [np.abs(np.asarray(r["estimate"], float) - np.asarray(r["truth"])) for r in (reference, variant)]
    assert variant["paired_gain"] == pytest.approx(float(np.mean(err[0] - err[1])))
    assert (variant["paired_gain"], variant["paired_gain_se"]) == paired_gap(variant, reference)


def test_trained_weights_of_a_run_without_a_moving_average_is_a_one_line_error(monkeypatch, capsys):
    class NoAverage:  # what Run.resume returns for a run with train.ema_decay = 0, as far as main looks
        state = dataclasses.make_dataclass("State", [("average", object, None)])()
        closed = False

        def close(self):
            NoAverage.closed = True

    monkeypatch.setattr(planner_variants.Run, "resume", staticmethod(lambda path: NoAverage()))
    with pytest.raises(SystemExit):
        planner_variants.main(["some/run", "--trained-weights"])
    assert "keeps no moving average" in capsys.readouterr().err and NoAverage.closed

"""experiments/compare_finals.py: per-seed gaps in standard errors and the pooled difference."""

import importlib.util
import json
import os

import pytest

_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments", "compare_finals.py")
_spec = importlib.util.spec_from_file_location("compare_finals", _PATH)
compare_finals = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare_finals)


def _write(tmp_path, name, seed, mae, se):
    path = tmp_path / f"{name}{seed}.json"
    path.write_text(json.dumps({"seed": seed, "mae": mae, "mae_se": se, "contact_rate": 0.5}))
    return str(path)


@pytest.mark.fast
def test_gaps_and_pooled_difference(tmp_path):
    a = compare_finals.load_by_seed([_write(tmp_path, "a", 0, 0.01, 0.003), _write(tmp_path, "a", 1, 0.02, 0.004)])
    b = compare_finals.load_by_seed([_write(tmp_path, "b", 0, 0.015, 0.004), _write(tmp_path, "b", 1, 0.02, 0.003)])
    text = compare_finals.table(a, b, {})
    assert "| 0 | 0.0100 +- 0.0030 | 0.0150 +- 0.0040 | +1.0 SE |" in text  # 0.005 / 0.005
    assert "| 1 | 0.0200 +- 0.0040 | 0.0200 +- 0.0030 | +0.0 SE |" in text
    # mean difference 0.0025, SE sqrt(2 * 0.005^2) / 2 = 0.00354
    assert "B - A = 0.0025 +- 0.0035 (+0.7 SE)" in text
    with pytest.raises(SystemExit, match=r"seeds \[1\]"):
        compare_finals.table(a, {0: b[0]}, {})

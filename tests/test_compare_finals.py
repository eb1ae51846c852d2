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


@pytest.mark.fast
def test_a_row_of_a_json_lines_file(tmp_path):
    """FILE@N reads line N of a JSON-lines file (planner_variants' rows); a row needs a seed."""
    path = tmp_path / "variants.jsonl"
    path.write_text("\n".join(json.dumps({"seed": 2, "mae": m, "mae_se": 0.001, "contact_rate": 0.5})
                              for m in (0.01, 0.02)) + "\n")
    assert compare_finals.load_by_seed([f"{path}@1"])[2]["mae"] == 0.02
    with pytest.raises(SystemExit, match="lines 0-1"):
        compare_finals.load_by_seed([f"{path}@2"])
    (tmp_path / "old.jsonl").write_text(json.dumps({"mae": 0.01, "mae_se": 0.001}) + "\n")
    with pytest.raises(SystemExit, match="has no seed"):
        compare_finals.load_by_seed([f"{tmp_path / 'old.jsonl'}@0"])

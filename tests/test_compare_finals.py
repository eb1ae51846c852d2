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
    with pytest.raises(SystemExit, match="nope.json: No such file"):
        compare_finals.load_by_seed([str(tmp_path / "nope.json")])
    with pytest.raises(SystemExit, match="has no seed"):
        compare_finals.load_by_seed([f"{tmp_path / 'old.jsonl'}@0"])


@pytest.mark.fast
def test_paired_gap_over_the_episodes(tmp_path):
    """Rows that hold each episode's truth and estimate get a paired gap: the mean of |e_B| - |e_A|
    over its standard error; a row without them gets "-"; different truths are a one-line error."""
    truth = [1.0, 1.2, 1.4, 1.6]
    def row(name, seed, estimate, truth=truth):
        err = [abs(e - t) for e, t in zip(estimate, truth)]
        path = tmp_path / f"{name}{seed}.json"
        path.write_text(json.dumps({"seed": seed, "mae": sum(err) / 4, "mae_se": 0.05, "contact_rate": 0.5,
                                    "truth": truth, "estimate": estimate}))
        return str(path)
    a = compare_finals.load_by_seed([row("a", 0, [1.1, 1.2, 1.5, 1.6])])  # |e| 0.1, 0, 0.1, 0
    b = compare_finals.load_by_seed([row("b", 0, [1.2, 1.3, 1.6, 1.9])])  # |e| 0.2, 0.1, 0.2, 0.3
    text = compare_finals.table(a, b, {})
    # mean 0.15, std (ddof 1) 0.1, SE 0.05 -> +3.0 SE; unpaired: 0.15 / sqrt(2 * 0.05^2) = +2.1 SE
    assert "| +2.1 SE | 0.1500 +- 0.0500 (+3.0 SE) |" in text
    assert "paired over the episodes: B - A = 0.1500 +- 0.0500 (+3.0 SE)" in text
    plain = compare_finals.load_by_seed([_write(tmp_path, "c", 0, 0.2, 0.05)])
    text = compare_finals.table(a, plain, {})
    assert "| - |" in text and "paired over" not in text
    other = compare_finals.load_by_seed([row("d", 0, [1.2, 1.3, 1.6, 1.9], truth=[1.0, 1.2, 1.4, 1.7])])
    with pytest.raises(SystemExit, match="seed 0: paired_gap: .* different properties"):
        compare_finals.table(a, other, {})


@pytest.mark.fast
def test_machines_line_names_each_sides_cpus():
    """Rows that record their machine (activetouch.machine.describe) get a line naming them."""
    from activetouch import machine

    here = machine.describe()
    assert here["cores"] >= 1 and here["isa"] in ("avx512f", "avx2", "avx", "")
    avx = dict(here, xla_flags="--xla_cpu_max_isa=AVX")
    a = {0: {"machine": here}, 1: {"machine": here}}
    assert compare_finals.machines_line({0: {}}, {0: {}}) is None  # older rows record none
    line = compare_finals.machines_line(a, {0: {"machine": avx}, 1: {}})
    assert line.startswith(f"machines: A on {here['cpu']} ({here['cpu_id']}, {here['isa']})")
    assert line.endswith("; B on " + compare_finals._machine({"machine": avx}) + " / not recorded")
    assert "XLA_FLAGS=--xla_cpu_max_isa=AVX / " in line


@pytest.mark.fast
def test_groups_of_draws_and_the_spread_over_them(tmp_path, capsys, monkeypatch):
    """Several --a/--b groups (machines): each (group, seed) is a draw, and the last line takes the
    draws as the sample, the standard error from their spread, and counts draws past 2 and 3 SE."""
    g0 = [_write(tmp_path, "a", 0, 0.010, 0.001), _write(tmp_path, "b", 0, 0.020, 0.001)]  # +7.1 SE
    (tmp_path / "m1").mkdir()
    g1 = [_write(tmp_path / "m1", "a", 0, 0.014, 0.001), _write(tmp_path / "m1", "b", 0, 0.018, 0.001)]  # +2.8 SE
    hand = _write(tmp_path, "h", 0, 0.002, 0.0001)
    monkeypatch.setattr("sys.argv", ["compare_finals", "--a", g0[0], "--b", g0[1], "--a", g1[0], "--b", g1[1],
                                     "--hand", hand])
    compare_finals.main()
    text = capsys.readouterr().out
    assert "| 0/0 | 0.0100 +- 0.0010 | 0.0200 +- 0.0010 | +7.1 SE | - | 5.0 |" in text
    assert "| 1/0 | 0.0140 +- 0.0010 | 0.0180 +- 0.0010 | +2.8 SE | - | 7.0 |" in text
    # differences 0.010 and 0.004: mean 0.007, sd 0.00424, SE 0.003 -> t +2.3
    assert ("across the 2 draws: B - A = 0.0070 +- 0.0030 (sd over the draws / sqrt(n); t +2.3); "
            "draws >= 2 SE below B: 2 of 2, >= 3 SE: 1 of 2 (unpaired per draw)") in text
    monkeypatch.setattr("sys.argv", ["compare_finals", "--a", g0[0], "--b", g0[1], "--a", g1[0]])
    with pytest.raises(SystemExit):
        compare_finals.main()
    assert "2 --a groups need as many --b groups (got 1)" in capsys.readouterr().err

"""Compare two methods' final evaluations seed by seed, and pooled over the seeds.

    python experiments/compare_finals.py \
        --a experiments/results/ablate/height_mpc_cem3_seed?_avx.json \
        --b experiments/results/ablate/height_random_seed?_avx.json

Each file is one run's final evaluation: an `experiments/ablate.py` output line or a sweep's
`final.json` (keys seed, mae, mae_se, contact_rate); FILE@N is line N (from 0) of a JSON-lines
file, e.g. a row of `experiments/planner_variants.py`. Runs are paired by seed (each seed's 100
final episodes have the same properties for every method). Prints a markdown table: per seed, how
far A lies below B in standard errors, (B - A) / sqrt(se_A^2 + se_B^2), and the ratio to
--hand's MAE when given; then the mean over the seeds of B - A with its standard error
sqrt(sum of se^2) / n, which pools the 100 x n episodes. Where both rows of a seed hold each
episode's truth and estimate (the rows written since 2026-12-21), a second gap is paired over the
episodes: the mean of |error of B| - |error of A| over its standard error (the same properties
make one episode's errors correlated, so this is the paired design's test; "-" where a row lacks
them), pooled the same way when every seed has it. Rows that record their machine (written since
2026-12-22: activetouch.machine) add a line naming the CPUs and XLA flags each side ran on.
"""

from __future__ import annotations

import argparse
import json
import math

from activetouch.demo import gap_in_se, paired_gap


def load_row(path: str) -> dict:
    """The JSON object in `path`, or line N of a JSON-lines file given as `path@N`."""
    name, _, line = path.rpartition("@") if "@" in path else (path, "", "")
    with open(name) as f:
        if not line:
            return json.load(f)
        rows = [json.loads(text) for text in f if text.strip()]
    if not line.isdigit() or int(line) >= len(rows):
        raise SystemExit(f"compare_finals: {path}: {name} has lines 0-{len(rows) - 1}")
    return rows[int(line)]


def load_by_seed(paths: list[str]) -> dict[int, dict]:
    """{seed: run} from final-evaluation JSON files; a one-line error on a repeated seed."""
    runs = {}
    for path in paths:
        run = load_row(path)
        if "seed" not in run:
            raise SystemExit(f"compare_finals: {path} has no seed")
        if run["seed"] in runs:
            raise SystemExit(f"compare_finals: seed {run['seed']} appears twice ({path})")
        if not all(math.isfinite(run[k]) for k in ("mae", "mae_se")):
            raise SystemExit(f"compare_finals: non-finite mae or mae_se in {path}")
        runs[run["seed"]] = run
    return runs


def table(a: dict[int, dict], b: dict[int, dict], hand: dict[int, dict]) -> str:
    seeds = sorted(a)
    missing = [s for s in seeds if s not in b or (hand and s not in hand)]
    if missing:
        raise SystemExit(f"compare_finals: seeds {missing} of --a have no run in --b or --hand")
    paired = {}
    for s in seeds:
        try:
            paired[s] = paired_gap(a[s], b[s])
        except ValueError as e:
            raise SystemExit(f"compare_finals: seed {s}: {e}") from None
    rows = ["| seed | A: MAE +- SE | B: MAE +- SE | A below B | paired: B - A over the episodes | A / hand "
            "| contact A / B |", "|---|---|---|---|---|---|---|"]
    for s in seeds:
        ratio = f"{a[s]['mae'] / hand[s]['mae']:.1f}" if hand else ""
        gap, se = paired[s] or (None, None)
        pair = "-" if gap is None else f"{gap:.4f} +- {se:.4f} ({gap / se:+.1f} SE)"
        rows.append(f"| {s} | {a[s]['mae']:.4f} +- {a[s]['mae_se']:.4f} | {b[s]['mae']:.4f} +- {b[s]['mae_se']:.4f} "
                    f"| {gap_in_se(a[s], b[s]):+.1f} SE | {pair} | {ratio} "
                    f"| {a[s]['contact_rate']:.0%} / {b[s]['contact_rate']:.0%} |")
    n = len(seeds)
    diff = sum(b[s]["mae"] - a[s]["mae"] for s in seeds) / n
    se = math.sqrt(sum(a[s]["mae_se"] ** 2 + b[s]["mae_se"] ** 2 for s in seeds)) / n
    mean_a = sum(a[s]["mae"] for s in seeds) / n
    mean_b = sum(b[s]["mae"] for s in seeds) / n
    rows.append(f"\nmean over {n} seeds: A {mean_a:.4f}, B {mean_b:.4f}; B - A = {diff:.4f} +- {se:.4f} "
                f"({diff / se:+.1f} SE)")
    if all(p is not None for p in paired.values()):
        p_diff = sum(paired[s][0] for s in seeds) / n
        p_se = math.sqrt(sum(paired[s][1] ** 2 for s in seeds)) / n
        rows.append(f"paired over the episodes: B - A = {p_diff:.4f} +- {p_se:.4f} ({p_diff / p_se:+.1f} SE)")
    return "\n".join(rows)


def _machine(run: dict) -> str:
    m = run.get("machine")
    if m is None:
        return "not recorded"
    return f"{m['cpu']} ({m['cpu_id']}, {m['isa']})" + (f" XLA_FLAGS={m['xla_flags']}" if m["xla_flags"] else "")


def machines_line(a: dict[int, dict], b: dict[int, dict]) -> str | None:
    """'machines: A on ..., B on ...' from the rows' `machine` (None when no row has one)."""
    if not any("machine" in r for r in (*a.values(), *b.values())):
        return None
    side = {name: sorted({_machine(r) for r in runs.values()}) for name, runs in (("A", a), ("B", b))}
    return "machines: " + "; ".join(f"{name} on {' / '.join(ms)}" for name, ms in side.items())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", nargs="+", required=True, help="final-evaluation JSON files of method A")
    p.add_argument("--b", nargs="+", required=True, help="those of method B, the same seeds")
    p.add_argument("--hand", nargs="*", default=[], help="optional: the hand policy's, for the ratio")
    args = p.parse_args()
    a, b = load_by_seed(args.a), load_by_seed(args.b)
    print(table(a, b, load_by_seed(args.hand) if args.hand else {}))
    if (line := machines_line(a, b)) is not None:
        print(line)


if __name__ == "__main__":
    main()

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

--a, --b (and --hand) may each be given several times, one group of files per machine or XLA
setting: group k of --a pairs with group k of --b (one --hand group serves them all), and each
(group, seed) is a draw, labelled "k/seed". With two draws or more a last line treats the draws
as the sample, since the loop amplifies a CPU's last-bit differences into different runs: the
mean over the draws of B - A with the standard error of the draws' spread (sd / sqrt(n)), and
how many draws lie below B by >= 2 and >= 3 standard errors (paired where every draw has it).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from activetouch.demo import gap_in_se, in_standard_errors, paired_gap


def load_row(path: str) -> dict:
    """The JSON object in `path`, or line N of a JSON-lines file given as `path@N`."""
    name, _, line = path.rpartition("@") if "@" in path else (path, "", "")
    try:
        with open(name) as f:
            if not line:
                return json.load(f)
            rows = [json.loads(text) for text in f if text.strip()]
    except OSError as e:
        raise SystemExit(f"compare_finals: {path}: {e.strerror}") from None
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


def load_groups(groups: list[list[str]]) -> dict:
    """{seed: run} for one group of files, {(group, seed): run} for several (see load_by_seed)."""
    if len(groups) == 1:
        return load_by_seed(groups[0])
    return {(g, s): run for g, paths in enumerate(groups) for s, run in load_by_seed(paths).items()}


def _label(draw) -> str:
    """'seed' for a draw keyed by its seed, 'group/seed' for one keyed by (group, seed)."""
    return "/".join(map(str, draw)) if isinstance(draw, tuple) else str(draw)


def _hand_for(draw, hand: dict) -> dict | None:
    """The hand run of `draw`: its own, or its seed's when --hand is one group for all draws."""
    if draw in hand:
        return hand[draw]
    return hand.get(draw[1]) if isinstance(draw, tuple) else None


def table(a: dict, b: dict, hand: dict) -> str:
    seeds = sorted(a)
    missing = [_label(s) for s in seeds if s not in b or (hand and _hand_for(s, hand) is None)]
    if missing:
        raise SystemExit(f"compare_finals: seeds [{', '.join(missing)}] of --a have no run in --b or --hand")
    paired = {}
    for s in seeds:
        try:
            paired[s] = paired_gap(a[s], b[s])
        except ValueError as e:
            raise SystemExit(f"compare_finals: seed {_label(s)}: {e}") from None
    unit = "draw" if isinstance(seeds[0], tuple) else "seed"
    rows = [f"| {unit} | A: MAE +- SE | B: MAE +- SE | A below B | paired: B - A over the episodes | A / hand "
            "| contact A / B |", "|---|---|---|---|---|---|---|"]
    for s in seeds:
        ratio = f"{a[s]['mae'] / _hand_for(s, hand)['mae']:.1f}" if hand else ""
        gap, se = paired[s] or (None, None)
        pair = "-" if gap is None else f"{gap:.4f} +- {se:.4f} ({in_standard_errors(gap, se):+.1f} SE)"
        rows.append(f"| {_label(s)} | {a[s]['mae']:.4f} +- {a[s]['mae_se']:.4f} "
                    f"| {b[s]['mae']:.4f} +- {b[s]['mae_se']:.4f} | {gap_in_se(a[s], b[s]):+.1f} SE | {pair} | {ratio} "
                    f"| {a[s]['contact_rate']:.0%} / {b[s]['contact_rate']:.0%} |")
    n = len(seeds)
    diff = sum(b[s]["mae"] - a[s]["mae"] for s in seeds) / n
    se = math.sqrt(sum(a[s]["mae_se"] ** 2 + b[s]["mae_se"] ** 2 for s in seeds)) / n
    mean_a = sum(a[s]["mae"] for s in seeds) / n
    mean_b = sum(b[s]["mae"] for s in seeds) / n
    rows.append(f"\nmean over {n} {unit}s: A {mean_a:.4f}, B {mean_b:.4f}; B - A = {diff:.4f} +- {se:.4f} "
                f"({in_standard_errors(diff, se):+.1f} SE)")
    if all(p is not None for p in paired.values()):
        p_diff = sum(paired[s][0] for s in seeds) / n
        p_se = math.sqrt(sum(paired[s][1] ** 2 for s in seeds)) / n
        rows.append(f"paired over the episodes: B - A = {p_diff:.4f} +- {p_se:.4f} ({in_standard_errors(p_diff, p_se):+.1f} SE)")
    if n >= 2:
        rows.append(across_draws(a, b, paired))
    return "\n".join(rows)


def across_draws(a: dict, b: dict, paired: dict) -> str:
    """The draws as the sample: mean of B - A over them +- sd / sqrt(n), and how many draws lie
    below B by >= 2 and >= 3 standard errors (paired where every draw has it, else unpaired)."""
    draws = sorted(a)
    diff = np.array([b[s]["mae"] - a[s]["mae"] for s in draws])
    se = diff.std(ddof=1) / math.sqrt(diff.size)
    use_paired = all(p is not None for p in paired.values())
    z = np.array([in_standard_errors(*paired[s]) if use_paired else gap_in_se(a[s], b[s]) for s in draws])
    t = f"{diff.mean() / se:+.1f}" if se > 0 else "n/a: the draws agree exactly"
    return (f"across the {z.size} draws: B - A = {diff.mean():.4f} +- {se:.4f} (sd over the draws / sqrt(n); "
            f"t {t}); draws >= 2 SE below B: {int((z >= 2).sum())} of {z.size}, "
            f">= 3 SE: {int((z >= 3).sum())} of {z.size} ({'paired' if use_paired else 'unpaired'} per draw)")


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
    p.add_argument("--a", nargs="+", action="append", required=True,
                   help="final-evaluation JSON files of method A; repeat for another group (machine)")
    p.add_argument("--b", nargs="+", action="append", required=True, help="those of method B, the same seeds")
    p.add_argument("--hand", nargs="+", action="append", default=[],
                   help="optional: the hand policy's, for the ratio (one group for all, or one per group)")
    args = p.parse_args()
    if len(args.a) != len(args.b) or len(args.hand) not in (0, 1, len(args.a)):
        p.error(f"{len(args.a)} --a groups need as many --b groups (got {len(args.b)}) and 0, 1 or "
                f"{len(args.a)} --hand groups (got {len(args.hand)})")
    a, b = load_groups(args.a), load_groups(args.b)
    print(table(a, b, load_groups(args.hand) if args.hand else {}))
    if (line := machines_line(a, b)) is not None:
        print(line)


if __name__ == "__main__":
    main()

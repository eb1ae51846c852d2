"""Where the plan's time goes on the GPU, in one call: `python experiments/gpu/plan_profile.py`
(wrapper: `bash experiments/gpu/plan_profile.sh`).

Prints JSON lines (also appended to $OUT/plan_profile.jsonl when $OUT is set, flushed per line):

    part=versions  device, versions, which activetouch is imported
    part=time      plan_jit at K = 4096, H = 10 per variant: ms_per_plan (median), ms_min,
                   compile_s and the variant's settings (`activetouch.benchmarks.plan.time_plan`)
    part=profile   per (variant, trace line) of a jax.profiler trace around 3 plan calls: total
                   ms per call, event count, top 25 event names by time
    part=profile_summary  per variant: event time and busy time (union of intervals) per call
                   against the wall time per call
    part=error / skipped  a part that failed (with its error) or did not fit --deadline-s

Order: the baseline and small_solve="unrolled" first, their profiles next, then the rest
(implicit_steps 1/2/5 with the faster small solve, matmul precision highest/bfloat16, K = 16384
baseline and best). Without a "/device:GPU" plane (CPU, or no CUPTI) the host plane's XLA lines
are aggregated instead. --quick: K = 256 and fewer variants, a CPU smoke test.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import statistics
import sys
import tempfile
import time
import traceback

import jax

NAME_CHARS = 120
TOP = 25


# ------------------------------------------------------------------------------------------------
# Output


class Emitter:
    """Writes one JSON record per line to stdout and, if path is given, appends it there."""

    def __init__(self, path: str | None):
        self.path = path

    def __call__(self, record: dict) -> None:
        line = json.dumps(record, default=str)
        print(line, flush=True)
        if self.path:
            with open(self.path, "a") as f:
                f.write(line + "\n")
                f.flush()


def guarded(emit, part: str, fn, *args, **kwargs):
    """fn(*args, **kwargs), or None after emitting an error record (the script goes on)."""
    try:
        return fn(*args, **kwargs)
    except Exception as exc:  # every part is best effort: report and continue
        tb = traceback.format_exc().strip().splitlines()[-6:]
        emit({"part": "error", "of": part, "error": f"{type(exc).__name__}: {exc}"[:2000], "traceback": tb})
        print(f"[plan_profile] {part} failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return None


# ------------------------------------------------------------------------------------------------
# Variants and timing


def variant(name: str, k: int, horizon: int, precision: str = "default", **plan_fields) -> dict:
    """A plan variant: {"name", "k", "horizon", "precision", "fields"} (RolloutConfig fields)."""
    return {"name": name, "k": k, "horizon": horizon, "precision": precision, "fields": plan_fields}


def plan_config(v: dict):
    from activetouch.belief_rollout import RolloutConfig
    from activetouch.mpc import PlanConfig

    return PlanConfig(num_candidates=v["k"], horizon=v["horizon"], rollout=RolloutConfig(**v["fields"]))


def settings(v: dict) -> dict:
    """The variant's settings as recorded (the resolved rollout settings)."""
    c = plan_config(v)
    r = c.rollout
    return {"variant": v["name"], "candidates": c.num_candidates, "horizon": c.horizon,
            "small_solve": r.small_solve, "implicit_steps": r.implicit_steps,
            "implicit_jacobian": r.implicit_jacobian,
            "scan_unroll": r.scan_unroll, "matmul_precision": v["precision"]}


def time_without_nan_check(params, belief, config, repeats: int) -> dict:
    """Fallback when `time_plan` refuses NaN costs (e.g. bfloat16): wall ms of plan_jit calls and
    the NaN count of the last one."""
    from activetouch.mpc import plan_jit

    keys = jax.random.split(jax.random.key(1), repeats + 1)
    t0 = time.perf_counter()
    jax.block_until_ready(plan_jit(params, belief, keys[0], config))
    compile_s = time.perf_counter() - t0
    times, info = [], None
    for key in keys[1:]:
        t = time.perf_counter()
        action, info = plan_jit(params, belief, key, config)
        jax.block_until_ready(action)
        times.append(1e3 * (time.perf_counter() - t))
    return {"ms_per_plan": statistics.median(times), "ms_min": min(times), "compile_s": compile_s,
            "num_nan_costs": int(info.num_nan_costs)}


def time_variant(params, belief, v: dict, repeats: int) -> dict:
    """One part=time record for variant v."""
    from activetouch.benchmarks.plan import time_plan

    config = plan_config(v)
    rec = {"part": "time", **settings(v)}
    with jax.default_matmul_precision(v["precision"]):
        try:
            rec.update(time_plan(params, belief, config, repeats))
            rec["num_nan_costs"] = 0
        except FloatingPointError as exc:
            rec["nan_error"] = str(exc)
            rec.update(time_without_nan_check(params, belief, config, repeats))
    return rec


def faster_small_solve(timed: dict) -> str:
    """"lapack" or "unrolled": whichever of the baseline / unrolled records timed faster."""
    base, unrolled = timed.get("baseline"), timed.get("unrolled")
    if base and unrolled:
        return "unrolled" if unrolled["ms_per_plan"] < base["ms_per_plan"] else "lapack"
    return "unrolled" if unrolled else "lapack"


def best_default_precision(timed: dict, variants: dict) -> dict | None:
    """The fastest timed variant at default matmul precision and K of the baseline."""
    ok = [n for n, r in timed.items() if r and variants[n]["precision"] == "default"
          and r.get("num_nan_costs", 0) == 0 and variants[n]["k"] == variants["baseline"]["k"]]
    return variants[min(ok, key=lambda n: timed[n]["ms_per_plan"])] if ok else None


# ------------------------------------------------------------------------------------------------
# Trace parsing (pure functions of (name, start_ns, duration_ns) triples)


def aggregate(events) -> dict:
    """{name: [total_ns, count]} over events: iterable of (name, start_ns, duration_ns)."""
    out: dict = {}
    for name, _, dur in events:
        slot = out.setdefault(name, [0.0, 0])
        slot[0] += dur
        slot[1] += 1
    return out


def busy_ns(events) -> float:
    """Length of the union of the intervals [start, start + duration) of events (nested or
    overlapping events counted once)."""
    total, end = 0.0, -float("inf")
    for start, stop in sorted((s, s + d) for _, s, d in events):
        if stop <= end:
            continue
        total += stop - max(start, end)
        end = stop
    return total


def top_names(agg: dict, calls: int, top: int = TOP) -> list:
    """[[name (truncated), ms per call, count per call], ...] by total time, at most `top`."""
    ranked = sorted(agg.items(), key=lambda kv: -kv[1][0])[:top]
    return [[name[:NAME_CHARS], round(ns / calls / 1e6, 4), round(n / calls, 2)] for name, (ns, n) in ranked]


def trace_lines(profile) -> tuple[str, list]:
    """("device", [(plane, line, events)]) for every line of the "/device:GPU" planes, or
    ("host_xla", ...) for the host plane's lines whose name contains "XLA" when there is none.
    events: list of (name, start_ns, duration_ns)."""
    def collect(planes, keep_line):
        return [(p.name, ln.name, [(e.name, e.start_ns, e.duration_ns) for e in ln.events])
                for p in planes for ln in p.lines if keep_line(ln.name)]

    gpu = [p for p in profile.planes if p.name.startswith("/device:GPU")]
    if gpu:
        return "device", collect(gpu, lambda name: True)
    host = [p for p in profile.planes if p.name.startswith("/host:CPU")]
    return "host_xla", collect(host, lambda name: "xla" in name.lower())


def kernel_lines(source: str, lines: list) -> list:
    """The lines whose events are kernels: GPU "Stream" lines (all device lines if none are so
    named; derived lines such as "XLA Ops" would double count), else all host XLA lines."""
    if source == "device":
        streams = [ln for ln in lines if ln[1].startswith("Stream")]
        return streams or lines
    return lines


def line_records(variant_settings: dict, source: str, lines: list, calls: int) -> list[dict]:
    """One part=profile record per trace line."""
    records = []
    for plane, line, events in lines:
        agg = aggregate(events)
        records.append({
            "part": "profile", **variant_settings, "source": source, "plane": plane, "line": line,
            "ms_per_call": round(sum(v[0] for v in agg.values()) / calls / 1e6, 4),
            "busy_ms_per_call": round(busy_ns(events) / calls / 1e6, 4),
            "events": len(events), "events_per_call": round(len(events) / calls, 2),
            "distinct_names": len(agg), "top": top_names(agg, calls),
        })
    return records


def summary_record(variant_settings: dict, source: str, lines: list, calls: int, wall_ms: float,
                   untraced_ms: float | None) -> dict:
    """part=profile_summary: kernel time per call (sum and union over the kernel lines) vs wall."""
    kernels = [e for _, _, events in kernel_lines(source, lines) for e in events]
    sum_ms = sum(d for _, _, d in kernels) / calls / 1e6
    busy_ms = busy_ns(kernels) / calls / 1e6
    return {"part": "profile_summary", **variant_settings, "source": source,
            "kernel_lines": [ln for _, ln, _ in kernel_lines(source, lines)],
            "kernels_per_call": round(len(kernels) / calls, 2),
            "kernel_sum_ms_per_call": round(sum_ms, 4), "kernel_busy_ms_per_call": round(busy_ms, 4),
            "wall_ms_per_call_traced": round(wall_ms, 4), "wall_ms_per_call_untraced": untraced_ms,
            "idle_ms_per_call": round(wall_ms - busy_ms, 4),
            "busy_fraction": round(busy_ms / wall_ms, 4) if wall_ms > 0 else None}


# ------------------------------------------------------------------------------------------------
# Tracing


def trace_calls(params, belief, config, trace_dir: str, calls: int) -> tuple[str, float]:
    """Warm plan_jit up, trace `calls` calls; returns (the .xplane.pb path, wall ms per call)."""
    from activetouch.mpc import plan_jit

    keys = jax.random.split(jax.random.key(7), calls + 1)
    jax.block_until_ready(plan_jit(params, belief, keys[0], config))
    jax.profiler.start_trace(trace_dir)
    try:
        t = time.perf_counter()
        for key in keys[1:]:
            jax.block_until_ready(plan_jit(params, belief, key, config)[0])
        wall_ms = 1e3 * (time.perf_counter() - t) / calls
    finally:
        jax.profiler.stop_trace()
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True), key=os.path.getmtime)
    if not files:
        raise FileNotFoundError(f"no .xplane.pb under {trace_dir}")
    return files[-1], wall_ms


def profile_variant(emit, params, belief, v: dict, trace_root: str, untraced_ms, calls: int = 3) -> None:
    """Trace variant v and emit its part=profile records and part=profile_summary."""
    from jax.profiler import ProfileData

    trace_dir = os.path.join(trace_root, v["name"])
    os.makedirs(trace_dir, exist_ok=True)
    with jax.default_matmul_precision(v["precision"]):
        path, wall_ms = trace_calls(params, belief, plan_config(v), trace_dir, calls)
    source, lines = trace_lines(ProfileData.from_file(path))
    s = settings(v)
    if not lines:
        raise RuntimeError(f"trace {path} has no {source} lines")
    for rec in line_records(s, source, lines, calls):
        emit(rec)
    emit(summary_record(s, source, lines, calls, wall_ms, untraced_ms))


# ------------------------------------------------------------------------------------------------
# Main


def variants_for(quick: bool, factored: bool = False) -> tuple[dict, int, int]:
    """(first variants by name, K, big K): the baseline and unrolled; the rest is added later.
    factored: only the all-implicit factored-Jacobian variant (timed and traced, nothing else)."""
    k = 256 if quick else 4096
    if factored:
        return {"factored_all": variant("factored_all", k, 10, implicit_steps=10, implicit_jacobian="factored")}, k, k
    first = {"baseline": variant("baseline", k, 10), "unrolled": variant("unrolled", k, 10, small_solve="unrolled")}
    return first, k, (512 if quick else 16384)


def later_variants(quick: bool, k: int, solve: str) -> dict:
    """implicit_steps and precision variants (fewer with quick)."""
    steps = (1,) if quick else (1, 2, 5)
    out = {f"implicit{r}_{solve}": variant(f"implicit{r}_{solve}", k, 10, small_solve=solve, implicit_steps=r)
           for r in steps}
    for prec in ("highest",) if quick else ("highest", "bfloat16"):
        out[f"precision_{prec}"] = variant(f"precision_{prec}", k, 10, precision=prec)
    return out


def versions_record() -> dict:
    import activetouch
    from activetouch.benchmarks.plan import _versions

    rec = {"part": "versions", **_versions(), "activetouch": os.path.dirname(activetouch.__file__),
           "devices": [str(d) for d in jax.devices()], "backend": jax.default_backend()}
    return rec


def setup_model():
    """(params, belief): the benchmark's learned model at the paper's sizes, random weights."""
    from activetouch.benchmarks.plan import _setup

    return _setup(0)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="K = 256, fewer variants (CPU smoke test)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls per variant (20; quick: 3)")
    p.add_argument("--factored", action="store_true",
                   help="only time and trace implicit_steps 10 with the factored Jacobian")
    p.add_argument("--deadline-s", type=float, default=380.0, help="skip what starts after this")
    p.add_argument("--trace-dir", default=None, help="keep the traces here (default: a temp dir)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    t0 = time.monotonic()
    out_dir = os.environ.get("OUT")
    emit = Emitter(os.path.join(out_dir, "plan_profile.jsonl") if out_dir else None)
    repeats = args.repeats or (3 if args.quick else 20)
    trace_root = args.trace_dir or tempfile.mkdtemp(prefix="plan_profile_")

    def in_time(what: str) -> bool:
        left = args.deadline_s - (time.monotonic() - t0)
        if left <= 0:
            emit({"part": "skipped", "of": what, "elapsed_s": round(time.monotonic() - t0, 1)})
        return left > 0

    emit(guarded(emit, "versions", versions_record) or {"part": "versions", "failed": True})
    setup = guarded(emit, "setup", setup_model)
    if setup is None:
        return 1
    params, belief = setup

    first, k, big_k = variants_for(args.quick, args.factored)
    variants, timed = dict(first), {}

    def run_time(name):
        if in_time(f"time:{name}"):
            timed[name] = guarded(emit, f"time:{name}", time_variant, params, belief, variants[name], repeats)
            if timed[name]:
                timed[name]["elapsed_s"] = round(time.monotonic() - t0, 1)
                emit(timed[name])

    for name in first:
        run_time(name)
    for name in first:
        if in_time(f"profile:{name}"):
            untraced = (timed.get(name) or {}).get("ms_per_plan")
            guarded(emit, f"profile:{name}", profile_variant, emit, params, belief, variants[name],
                    trace_root, untraced)

    later = {} if args.factored else (
        guarded(emit, "variants", later_variants, args.quick, k, faster_small_solve(timed)) or {})
    variants.update(later)
    for name in later:
        run_time(name)

    best = None if args.factored else guarded(emit, "best", best_default_precision, timed, variants)
    big = {} if args.factored else {"baseline": variants["baseline"]}
    if best is not None and best["name"] != "baseline":
        big[best["name"]] = best
    for name, v in big.items():
        big_name = f"{name}_k{big_k}"
        variants[big_name] = {**v, "name": big_name, "k": big_k}
        run_time(big_name)

    emit({"part": "done", "elapsed_s": round(time.monotonic() - t0, 1),
          "errors": sum(1 for n in variants if n in timed and timed[n] is None),
          "fastest": min((r["ms_per_plan"], n) for n, r in timed.items() if r) if any(timed.values()) else None})
    return 0


if __name__ == "__main__":
    sys.exit(main())

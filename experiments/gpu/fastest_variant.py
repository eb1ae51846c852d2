"""Prints the bench-plan arguments (--implicit-steps R --implicit-jacobian J) of the fastest plan
record at K = 4096 in a JSON-lines file (bench_gpu.sh's realtime search); nothing if none.
    python experiments/gpu/fastest_variant.py gpu_bench.jsonl"""

import json
import sys


def main(path: str) -> None:
    best = None
    with open(path) as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("benchmark") == "plan" and rec.get("candidates") == 4096 and "implicit_jacobian" in rec:
                if best is None or rec["ms_per_plan"] < best["ms_per_plan"]:
                    best = rec
    if best is not None:
        print(f"--implicit-steps {best['implicit_steps']} --implicit-jacobian {best['implicit_jacobian']}")


if __name__ == "__main__":
    main(sys.argv[1])

"""Command line: `activetouch {train,eval,plot,demo,bench} ...` (also `python -m activetouch`)."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from activetouch.benchmarks import NAMES as BENCH_NAMES


def _bench_module(name: str):
    return importlib.import_module(f"activetouch.benchmarks.{name}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="activetouch", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run the main job end to end on the CPU with defaults")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    demo.add_argument("--final-episodes", type=int, default=100,
                      help="episodes of the final evaluation of both methods (default 100)")
    demo.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                      help="override a field of the demo's config (activetouch/presets.py: demo_config) for "
                           "both methods, e.g. plan.candidates=waypoint (repeatable)")

    from activetouch.cli_run import add_eval_parser, add_plot_parser, add_train_parser

    add_train_parser(sub)
    add_eval_parser(sub)
    add_plot_parser(sub)

    bench = sub.add_parser("bench", help="benchmarks; each prints one JSON line per record")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    for name in BENCH_NAMES:
        p = bench_sub.add_parser(name, help=f"benchmark: {name}")
        p.add_argument("--json", action="store_true", help="print JSON lines only")
        _bench_module(name).add_arguments(p)
    p = bench_sub.add_parser("all", help="every benchmark with its defaults")
    p.add_argument("--json", action="store_true")
    return parser


def _print_records(records, as_json: bool) -> None:
    for rec in records:
        print(json.dumps(rec) if as_json else "  ".join(f"{k}={v}" for k, v in rec.items()))
        sys.stdout.flush()


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.command in ("demo", "train", "eval"):  # not bench: its records include compile times
        from activetouch import compile_cache

        compile_cache.enable()
    if args.command == "demo":
        from activetouch.demo import main as demo_main

        from activetouch.cli_run import _fail
        from activetouch.loop_config import apply_overrides
        from activetouch.presets import demo_config

        if args.final_episodes < 2:
            sys.exit(_fail(f"--final-episodes must be >= 2, got {args.final_episodes}"))
        try:  # validated before anything compiles
            apply_overrides(demo_config("mpc", args.seed), args.config).resolved()
        except (ValueError, TypeError) as e:
            sys.exit(_fail(str(e)))
        demo_main(seed=args.seed, out_dir=args.out, final_episodes=args.final_episodes,
                  config_overrides=args.config)
    elif args.command in ("train", "eval", "plot"):
        from activetouch.cli_run import run_command

        sys.exit(run_command(args))
    elif args.command == "bench":
        names = BENCH_NAMES if args.bench == "all" else (args.bench,)
        for name in names:
            module = _bench_module(name)
            if args.bench == "all":
                sub = argparse.ArgumentParser()
                module.add_arguments(sub)
                bench_args = sub.parse_args([])
            else:
                bench_args = args
            try:
                records = module.run(bench_args)
            except ValueError as e:  # bad arguments: one line, before anything compiles
                from activetouch.cli_run import _fail

                sys.exit(_fail(f"bench {name}: {e}"))
            _print_records(records, args.json)


if __name__ == "__main__":
    main()

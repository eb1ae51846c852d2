"""Benchmarks behind `activetouch bench NAME --json`.

Each module NAME.py exposes `add_arguments(parser)` and `run(args) -> list[dict]` (JSON records, one line each); their defaults (used by
`activetouch bench all`) must finish within about two minutes on a 2-core CPU.
"""

NAMES = ("env", "filter", "plan")

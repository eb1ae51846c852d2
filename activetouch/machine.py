"""What a result was measured on, for its row: the CPU (model, family/model numbers and widest
vector instruction set: XLA's CPU code, and so a run's last bits, depend on them), the XLA flags
(`--xla_cpu_max_isa=AVX`, the stand-in for another CPU) and the versions that change numbers.
Runs are bitwise repeatable only where all of these agree."""

from __future__ import annotations

import os
import platform


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo ({} where there is none, e.g. macOS)."""
    try:
        with open("/proc/cpuinfo") as f:
            block = f.read().split("\n\n")[0]
    except OSError:
        return {}
    return {k.strip(): v.strip() for k, _, v in (line.partition(":") for line in block.splitlines())}


def cpu() -> dict:
    """{"cpu": model name, "cpu_id": "family/model/stepping" (x86) or "", "isa": the widest of
    avx512f, avx2, avx the CPU has (or "" if none or unknown), "cores": os.cpu_count()}."""
    info = _cpuinfo()
    flags = set(info.get("flags", "").split())
    isa = next((f for f in ("avx512f", "avx2", "avx") if f in flags), "")
    ident = "/".join(info[k] for k in ("cpu family", "model", "stepping") if k in info)
    return {"cpu": info.get("model name") or platform.processor() or platform.machine(), "cpu_id": ident,
            "isa": isa, "cores": os.cpu_count()}


def cpu_key() -> str:
    """A folder name for what this CPU can execute: its cpu_id and a hash of its model name and
    every instruction-set flag (e.g. "25-1-1-3f2a9c0b1d4e"; "unknown-..." without /proc/cpuinfo)."""
    import hashlib

    this = cpu()
    flags = " ".join(sorted(_cpuinfo().get("flags", "").split()))
    digest = hashlib.sha256(f"{this['cpu']}|{flags}|{platform.machine()}".encode()).hexdigest()[:12]
    return f"{this['cpu_id'].replace('/', '-') or 'unknown'}-{digest}"


def describe() -> dict:
    """cpu() with the XLA flags and the versions of Python, jax, jaxlib, mujoco, flax, optax and numpy."""
    import flax
    import jax
    import jaxlib
    import mujoco
    import numpy as np
    import optax

    return {**cpu(), "xla_flags": os.environ.get("XLA_FLAGS", ""), "python": platform.python_version(),
            "jax": jax.__version__, "jaxlib": jaxlib.__version__, "mujoco": mujoco.__version__,
            "flax": flax.__version__, "optax": optax.__version__, "numpy": np.__version__}

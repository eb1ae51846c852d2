"""JAX's persistent compilation cache, one folder per CPU: a program compiled once is loaded from
disk afterwards, by this process, by the processes it starts and by later runs.

The executable loaded from the cache is the one a fresh compilation returns, so results do not
change, to the last bit. JAX keys its entries on the program, the compile options, the XLA flags
and the versions, but not on the CPU's instruction set: an entry written on one CPU may use
instructions another lacks. So the cache lives in a folder per CPU (`machine.cpu_key`), and a
clone shared between machines (a network home) keeps one cache for each.

Processes that compile the same program at once (the demo's two methods, `make sweep JOBS=n`, the
test workers) share the folder, which is what makes an empty cache pay. JAX writes an entry in
place and locks the folder only when the cache has a size limit, so a process can read an entry
another is still writing: JAX warns ("Error reading persistent compilation cache entry ...
incomplete or truncated stream") and compiles that program afresh, with the same result. A size
limit would lock, but JAX then reads every entry's size and access time on every write, a cost
that grows with the folder (the test suite caches thousands of programs), so the cache has none.
"""

from __future__ import annotations

import os

DEFAULT_ROOT = os.path.join(".cache", "jax")  # under the working directory, as runs/ is (`make clean` removes it)
DISABLE_VARIABLE = "ACTIVETOUCH_COMPILE_CACHE"  # set to 0 to compile everything afresh


def enable(root: str = DEFAULT_ROOT) -> str | None:
    """Turns the cache on, in root/<cpu_key()> (default: .cache/jax in the working directory, the
    repository's for the Makefile's targets), for this process and, through the environment, for
    the processes it starts; returns the folder (an absolute path). Where
    JAX_COMPILATION_CACHE_DIR (or another of the three settings) is set already, that value is
    kept; with ACTIVETOUCH_COMPILE_CACHE=0 nothing changes and it returns None. Call it before the
    first compilation."""
    if os.environ.get(DISABLE_VARIABLE, "1") == "0":
        return None
    import jax

    from activetouch.machine import cpu_key

    # JAX's settings (read from their upper-case environment variables when jax is imported): the
    # folder, and every compilation cached however short and small (JAX's defaults skip those under 1 s).
    defaults = {"jax_compilation_cache_dir": os.path.abspath(os.path.join(root, cpu_key())),
                "jax_persistent_cache_min_compile_time_secs": 0.0, "jax_persistent_cache_min_entry_size_bytes": 0}
    for name, default in defaults.items():
        value = os.environ.setdefault(name.upper(), str(default))
        jax.config.update(name, type(default)(value))
    return os.environ["JAX_COMPILATION_CACHE_DIR"]

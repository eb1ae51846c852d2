"""Shared test set-up: strict numerics so silent broadcasting and NaNs fail loudly, and JAX's
persistent compilation cache (activetouch.compile_cache: the repository's .cache/jax, a folder per
CPU, every compilation however short), so that a test compiling what an earlier test (or an
earlier `make test`) compiled loads it instead; the subprocesses that tests start inherit it
through the environment. Set JAX_COMPILATION_CACHE_DIR to use another folder."""

import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

from activetouch import compile_cache  # noqa: E402

compile_cache.enable(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".cache", "jax"))

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")

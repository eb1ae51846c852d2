"""activetouch.compile_cache: JAX's persistent compilation cache in a folder per CPU, set for the
process and (through the environment) for the processes it starts; a user's own setting wins."""

import json
import os
import subprocess
import sys

import pytest

from activetouch.machine import cpu_key

_SHOW = """
import json, os, sys
from activetouch import compile_cache
folder = compile_cache.enable(sys.argv[1])
import jax
print(json.dumps({"folder": folder, "config": jax.config.jax_compilation_cache_dir,
                  "min_s": jax.config.jax_persistent_cache_min_compile_time_secs,
                  "env": os.environ.get("JAX_COMPILATION_CACHE_DIR")}))
"""


def _enable_in_a_fresh_process(root, cwd=None, **env):
    clean = {k: v for k, v in os.environ.items()
             if not k.startswith("JAX_") and k != "ACTIVETOUCH_COMPILE_CACHE"}
    out = subprocess.run([sys.executable, "-c", _SHOW, str(root)], env=clean | env, capture_output=True,
                         text=True, timeout=120, check=True, cwd=cwd)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.fast
def test_the_cache_folder_is_the_cpus_and_reaches_child_processes(tmp_path):
    got = _enable_in_a_fresh_process(tmp_path)
    expected = os.path.join(str(tmp_path), cpu_key())
    assert got == {"folder": expected, "config": expected, "min_s": 0.0, "env": expected}
    relative = _enable_in_a_fresh_process(os.path.join(".cache", "jax"), cwd=tmp_path)  # the default root
    assert relative["folder"] == os.path.join(str(tmp_path), ".cache", "jax", cpu_key()) == relative["env"]


@pytest.mark.fast
def test_a_users_folder_is_kept_and_zero_turns_it_off(tmp_path):
    mine = str(tmp_path / "mine")
    got = _enable_in_a_fresh_process(tmp_path, JAX_COMPILATION_CACHE_DIR=mine)
    assert got["folder"] == got["config"] == got["env"] == mine
    off = _enable_in_a_fresh_process(tmp_path, ACTIVETOUCH_COMPILE_CACHE="0")
    assert off["folder"] is None and off["env"] is None and not off["config"]


@pytest.mark.fast
def test_the_cpu_key_is_one_folder_name_and_stable():
    key = cpu_key()
    assert key == cpu_key() and key and os.sep not in key and " " not in key

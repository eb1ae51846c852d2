"""activetouch/distributed.py: two CPU processes on localhost (jax.distributed.initialize, gloo
CPU collectives, coordinator on 127.0.0.1 with a free port), one global mesh of 2 devices (one
per process), give the same plan, env-batch plan and train step as one process with one device
(`distributed.selfcheck` in this pytest process).

Tolerance: rtol 1e-5 / atol 1e-6 (float32; the two compilations round differently); the best
candidate index exactly. Bounded: the processes are killed after TIMEOUT_S.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

# About 130 s of the default suite's CPU time on 2 cores (two processes compile the planner and a
# train step each), so it runs in `make test-slow`; tests/test_sharding.py keeps the same
# equalities on one process's devices in `make test`.
pytestmark = pytest.mark.slow

TIMEOUT_S = 420
RTOL, ATOL = 1e-5, 1e-6


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _json_line(text: str) -> dict:
    lines = [line for line in text.splitlines() if line.startswith("{")]  # gloo prints its own lines
    assert len(lines) == 1, text[-2000:]
    return json.loads(lines[0])


@pytest.fixture(scope="module")
def two_processes():
    port = _free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)  # one CPU device per process
    # no persistent compilation cache (tests/conftest.py): with it filled, the two processes hung
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "activetouch.distributed", "--coordinator", f"127.0.0.1:{port}",
             "--num-processes", "2", "--process-id", str(i), "--timeout-s", "120"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        for i in range(2)
    ]
    outputs = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=TIMEOUT_S)
            outputs.append((p.returncode, out, err))
    finally:
        for p in procs:  # only the two processes started here
            if p.poll() is None:
                p.kill()
                p.wait()
    for rc, out, err in outputs:
        assert rc == 0, err[-3000:]
    return [_json_line(out) for _, out, _ in outputs]


def test_two_processes_form_one_global_mesh(two_processes):
    for i, record in enumerate(two_processes):
        assert record["process_index"] == i and record["process_count"] == 2
        assert record["local_devices"] == 1 and record["global_devices"] == 2


def test_two_processes_agree_with_each_other_and_with_one_process(two_processes):
    import jax

    from activetouch import distributed, sharding

    assert jax.device_count() == 1
    want = distributed.selfcheck(sharding.make_mesh())
    for record in two_processes:
        assert record["plan_best_index"] == want["plan_best_index"]
        for name in ("plan_action", "plan_costs", "batch_actions", "batch_best_costs", "train_params", "train_loss"):
            np.testing.assert_allclose(record[name], want[name], rtol=RTOL, atol=ATOL, err_msg=name)
    # the step moved the parameters, so equal parameters are a real check
    params0 = np.concatenate([np.ravel(x) for x in jax.tree.leaves(distributed._tiny_problem()[0])])
    assert np.abs(np.asarray(want["train_params"]) - params0).max() > 1e-4

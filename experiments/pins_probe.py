"""Why the pins: time MJX on the CPU for a small quaternion chain under the installed jax.

Usage: python experiments/pins_probe.py   (prints one JSON line)
Run it in virtual environments with different jax versions to compare (BENCHMARKS.md, "Pins").
"""
import json
import os
import time

import jax
import mujoco
from mujoco import mjx

CHAIN_LINKS = 12
BATCH = 64
STEPS = int(os.environ.get("PROBE_STEPS", "25"))


def chain_xml(n: int) -> str:
    body = ""
    for _ in range(n):
        body += '<body pos="0 0 -0.1"><joint type="ball" damping="0.1"/><geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.1" contype="0" conaffinity="0"/>'
    body += "</body>" * n
    return f'<mujoco><option timestep="0.004"/><worldbody>{body}</worldbody></mujoco>'


def main() -> None:
    model = mujoco.MjModel.from_xml_string(chain_xml(CHAIN_LINKS))
    mx = mjx.put_model(model)
    dx = mjx.make_data(mx)
    keys = jax.random.split(jax.random.PRNGKey(0), BATCH)
    batch = jax.vmap(lambda k: dx.replace(qvel=jax.random.normal(k, dx.qvel.shape)))(keys)

    def many_steps(d):
        return jax.lax.fori_loop(0, STEPS, lambda _, x: mjx.step(mx, x), d)

    run = jax.jit(jax.vmap(many_steps))
    t0 = time.perf_counter()
    run(batch).qpos.block_until_ready()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        run(batch).qpos.block_until_ready()
        times.append(time.perf_counter() - t0)
    med = sorted(times)[2]
    print(json.dumps({"jax": jax.__version__, "mujoco_mjx": mujoco.__version__, "batch": BATCH,
                      "ms_per_physics_step_batch": round(1e3 * med / STEPS, 3),
                      "physics_steps_per_s": round(BATCH * STEPS / med), "compile_s": round(compile_s, 1)}))


if __name__ == "__main__":
    main()

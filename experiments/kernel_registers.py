"""Offline check of the Pallas covariance kernel's GPU code, no GPU needed: lowers the kernel to
its Triton module (TTIR) for an H100 with jax, then, where the `triton` package is importable,
compiles that module for sm_90 at each num_warps and prints ptxas's register, spill and shared
memory figures (what decides TRITON_PARAMS in activetouch/covariance_kernel.py).

    .venv/bin/python experiments/kernel_registers.py --ttir /tmp/cov.ttir      # stage 1: jax
    python3 -m venv /tmp/tv && /tmp/tv/bin/pip install triton                # any env with triton
    /tmp/tv/bin/python experiments/kernel_registers.py --compile /tmp/cov.ttir 4 8 16

Stage 1 uses jax's private GPU-info hook to name the card (there is none here)."""

from __future__ import annotations

import argparse
import os
import subprocess


def dump_ttir(path: str) -> None:
    import jax
    import jax.numpy as jnp
    from jax._src.pallas.triton import pallas_call_registration as registration

    from activetouch import covariance_kernel as ck

    gpu_info = registration.gpu_info_lib
    gpu_info.get_gpu_info = lambda: gpu_info.get_gpu_info_from_version(gpu_info.GpuVersion.H100)
    lower = registration.lowering.lower_jaxpr_to_triton_module

    def keep(*args, **kwargs):
        result = lower(*args, **kwargs)
        with open(path, "w") as f:
            f.write(result.module.operation.get_asm())
        return result

    registration.lowering.lower_jaxpr_to_triton_module = keep
    n, dp = 128, ck.padded_size(13)
    z = jnp.zeros
    args = (z((4, n, n)), z((4, dp, n)), z((n, 3 * n)), z((4, n)), z((4, 3 * n)), z((4, n)), z((4, n)), z((4, n)),
            z((4, n)), z((4, n, dp)))
    step = jax.jit(jax.vmap(ck.covariance_step, in_axes=(0, 0, None, 0, 0, 0, 0, 0, 0, 0)))
    jax.export.export(step, platforms=["cuda"], disabled_checks=[
        jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(*args)
    print(f"wrote the kernel's Triton module to {path}")


def compile_ttir(path: str, warps: list[int]) -> None:
    import triton
    from triton.backends.compiler import GPUTarget

    bin_dir = os.path.join(os.path.dirname(triton.__file__), "backends", "nvidia", "bin")
    ptxas = next(os.path.join(bin_dir, b) for b in ("ptxas-blackwell", "ptxas") if os.path.exists(os.path.join(bin_dir, b)))
    for nw in warps:
        compiled = triton.compile(path, target=GPUTarget("cuda", 90, 32), options={"num_warps": nw, "num_stages": 1})
        ptx_path = path + f".w{nw}.ptx"
        with open(ptx_path, "w") as f:
            f.write(compiled.asm["ptx"])
        res = subprocess.run([ptxas, "-v", "--gpu-name", "sm_90a", ptx_path, "-o", os.devnull],
                             capture_output=True, text=True)
        lines = [ln.split("info    :")[-1].strip() for ln in (res.stderr + res.stdout).splitlines()
                 if "Used" in ln or "spill" in ln]
        print(f"num_warps={nw}: shared memory {compiled.metadata.shared} B, wgmma {'wgmma' in compiled.asm['ptx']}; "
              + "; ".join(lines))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ttir", help="stage 1: write the kernel's Triton module here")
    p.add_argument("--compile", help="stage 2: compile this Triton module for sm_90")
    p.add_argument("warps", nargs="*", type=int, default=[4, 8, 16])
    args = p.parse_args()
    if not (args.ttir or args.compile):
        p.error("give --ttir PATH (stage 1) or --compile PATH (stage 2)")
    if args.ttir:
        dump_ttir(args.ttir)
    if args.compile:
        compile_ttir(args.compile, args.warps)


if __name__ == "__main__":
    main()

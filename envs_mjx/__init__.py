"""envs_mjx: Franka Panda touch tasks in MJX (GPU, fused) and C MuJoCo (CPU), from one MJCF."""

"""WOLF simulation: MuJoCo scenes, quadrotor dynamics and control, LiDAR, coverage, sim backend,
and the harness for simulated missions, benchmarks and dataset generation."""

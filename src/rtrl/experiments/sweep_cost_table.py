"""Measured training steps/s per (env, agent), one update thread, and acting steps/s
per env (written by benchmarks/sweep_cost.py on Intel(R) Xeon(R) Processor,
2026-12-15; Pendulum-v1 added by a second run of it).
Command: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sweep_cost.py --write
rtrl/Driving-v0 (the driving presets' conv networks, batch 256, 84 x 96 frames, fp32) by
hand from OMP_NUM_THREADS=1 python benchmarks/driving.py (docs/results/driving/).
"""

STEPS_PER_S: dict[tuple[str, str], float] = {
    ("Hopper-v5", "sac"): 90.0,
    ("Hopper-v5", "rtac"): 104.0,
    ("Walker2d-v5", "sac"): 88.8,
    ("Walker2d-v5", "rtac"): 116.8,
    ("HalfCheetah-v5", "sac"): 101.2,
    ("HalfCheetah-v5", "rtac"): 104.9,
    ("Ant-v5", "sac"): 74.8,
    ("Ant-v5", "rtac"): 96.1,
    ("Humanoid-v5", "sac"): 59.4,
    ("Humanoid-v5", "rtac"): 69.7,
    ("Reacher-v5", "sac"): 84.9,
    ("Reacher-v5", "rtac"): 108.8,
    ("Pendulum-v1", "sac"): 80.6,
    ("Pendulum-v1", "rtac"): 98.1,
    ("rtrl/Driving-v0", "sac"): 0.19,
    ("rtrl/Driving-v0", "rtac"): 0.21,
}
ACT_STEPS_PER_S: dict[str, float] = {
    "Hopper-v5": 6100.6,
    "Walker2d-v5": 4058.6,
    "HalfCheetah-v5": 8118.9,
    "Ant-v5": 2603.7,
    "Humanoid-v5": 3725.1,
    "Reacher-v5": 16126.1,
    "Pendulum-v1": 28926.0,
    "rtrl/Driving-v0": 68.0,
}
MACHINE = "Intel(R) Xeon(R) Processor"

"""Running the ``rtrl`` command in a subprocess, with tiny, fast command lines."""

from __future__ import annotations

import os
import subprocess
import sys

#: A run that updates early and often with tiny networks (seconds, not minutes).
TINY = [
    "--env", "Pendulum-v1",
    "--hidden-sizes", "16", "16",
    "--batch-size", "32",
    "--start-training", "100",
    "--log-every", "100",
    "--eval-every", "400",
    "--eval-episodes", "1",
    "--checkpoint-every", "200",
    "--buffer-capacity", "5000",
]  # fmt: skip


def rtrl_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "rtrl", *args]


def run_rtrl(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Run ``python -m rtrl ARGS`` in a subprocess with two threads, as in CI."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return subprocess.run(
        rtrl_command(*args), capture_output=True, text=True, timeout=timeout, env=env
    )

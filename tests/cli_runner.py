"""Running the ``rtrl`` command, in this process (fast) or in a subprocess (when the
process itself is the point: signals, locks, imports), with tiny, fast command lines."""

from __future__ import annotations

import contextlib
import io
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


def run_rtrl(*args: str) -> subprocess.CompletedProcess[str]:
    """Run ``rtrl ARGS`` in this process: its exit status and what it printed.

    Torch keeps the thread count the tests run with (one, see tests/conftest.py).
    """
    from rtrl.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(list(args))
        except SystemExit as exit_:  # argparse: --help, usage errors
            status = exit_.code if isinstance(exit_.code, int) else 1
    return subprocess.CompletedProcess(list(args), status, out.getvalue(), err.getvalue())


def run_rtrl_process(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Run ``python -m rtrl ARGS`` in a subprocess with one thread."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return subprocess.run(
        rtrl_command(*args), capture_output=True, text=True, timeout=timeout, env=env
    )

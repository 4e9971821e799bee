"""``rtrl export RUN_DIR [--out FILE]``: the run's policy as a torch-free ``.npz``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_parser(commands: Any) -> None:
    parser = commands.add_parser(
        "export",
        help="save a run's policy as a small numpy file that acts without torch",
        description=(
            "Export the policy of RUN_DIR's latest checkpoint to an .npz file. Load it with "
            "rtrl.nn.NumpyPolicy.load(FILE) (imports numpy only) and call .act(obs, "
            "deterministic=True): one observation of the run's env (real-time runs: s ⊕ a) "
            "to one action in [-1, 1] (rescale to the env's bounds)."
        ),
    )
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a folder of rtrl train")
    parser.add_argument("--out", type=Path, default=None, help="output file [RUN_DIR/policy.npz]")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from rtrl.training.evaluate_run import load_run_agent
    from rtrl.training.run_dir import RunDirError

    spec, agent, step = load_run_agent(args.run_dir)
    out = args.out or args.run_dir / "policy.npz"
    policy = agent.numpy_policy()
    policy.metadata.update(env=spec.env.id, real_time=spec.env.real_time, step=step)
    try:
        policy.save(out)
    except OSError as error:
        raise RunDirError(f"cannot write {str(out)!r}: {error}") from None
    print(f"{spec.agent} policy at step {step} -> {out} ({out.stat().st_size} bytes)")
    return 0

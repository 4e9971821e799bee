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
            "to one action in [-1, 1], the action a real-time observation carries; "
            ".to_env_action(action) (or .act_env(obs, ...)) rescales it to the env's own "
            "action bounds, which the file records, as the training env did."
        ),
    )
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a folder of rtrl train")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="PATH",
        help="output file [default: RUN_DIR/policy.npz]",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from rtrl.cli.errors import UserError
    from rtrl.training.evaluate_run import load_run_agent
    from rtrl.training.run_dir import RunDirError

    spec, agent, step = load_run_agent(args.run_dir)
    out = args.out or args.run_dir / "policy.npz"
    try:
        policy = agent.numpy_policy()
    except ValueError as error:  # conv networks have no numpy form
        raise UserError(f"cannot export {str(args.run_dir)!r}: {error}") from None
    policy.metadata.update(env=spec.env.id, real_time=spec.env.real_time, step=step)
    try:
        policy.save(out)
    except OSError as error:
        raise RunDirError(f"cannot write {str(out)!r}: {error}") from None
    print(f"{spec.agent} policy at step {step} -> {out} ({out.stat().st_size} bytes)")
    if policy.action_bounds is not None:
        print(
            f"act() gives actions in [-1, 1]; act_env() in the env's bounds {bounds_text(policy)}"
        )
    return 0


def bounds_text(policy: Any) -> str:
    """The policy's env action bounds, short: ``[-2.0, 2.0]`` when every component shares them."""
    low, high = (bound.tolist() for bound in policy.action_bounds)
    if len(set(low)) == 1 and len(set(high)) == 1:
        return f"[{low[0]}, {high[0]}]" + (f" (each of {len(low)})" if len(low) > 1 else "")
    return f"low {low}, high {high}"

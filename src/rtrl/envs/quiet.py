"""The known-harmless warnings that every MuJoCo command printed, silenced narrowly.

Two sources, each silenced for its own message only:

* Gymnasium's ``Box`` warns "Box low's (high's) precision lowered by casting to float32"
  when :func:`~rtrl.envs.make_env` casts float64 observations (every MuJoCo env) to
  float32: the cast is the point, so :func:`quiet_float32_cast` ignores those two
  messages, around the cast only.
* MuJoCo reports warnings from its C code through ``mju_user_warning``. With no handler
  set (the Python bindings set none) it prints them *and* appends them to
  ``MUJOCO_LOG.TXT`` in the working directory. Gymnasium's HalfCheetah model uses the
  deprecated compiler attribute ``settotalmass``, so every HalfCheetah command printed
  that deprecation and left the file behind. :func:`quiet_mujoco_warnings` installs a
  handler, once, that drops that message and turns every other one into a
  :class:`MujocoWarning` (or hands it to a handler installed before it), so nothing
  writes the log file.
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Callable, Iterator

PRECISION_LOWERED = r".*Box (low|high)'s precision lowered by casting to float32"
"""The two ``Box`` messages (after Gymnasium's colour codes) that the cast may emit."""

MUJOCO_HARMLESS = ("compiler attribute 'settotalmass' is deprecated",)
"""Starts of the MuJoCo messages that are dropped (Gymnasium's models, not the user's)."""

_mujoco_handler_installed = False


class MujocoWarning(UserWarning):
    """A warning from MuJoCo's C code (e.g. an unstable simulation)."""


@contextlib.contextmanager
def quiet_float32_cast() -> Iterator[None]:
    """Ignore the "precision lowered by casting to float32" warnings of ``Box`` inside."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", PRECISION_LOWERED, UserWarning)
        yield


def quiet_mujoco_warnings() -> None:
    """Install the MuJoCo warning handler (module docstring), if MuJoCo is installed.

    Safe to call any number of times: the handler is installed once per process.
    """
    global _mujoco_handler_installed
    if _mujoco_handler_installed:
        return
    _mujoco_handler_installed = True
    try:
        import mujoco
    except ImportError:  # not installed (or unusable): no MuJoCo env will run either
        return
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(mujoco_warning_handler(previous if callable(previous) else None))


def mujoco_warning_handler(previous: Callable[[str], None] | None) -> Callable[[str], None]:
    """A handler that drops :data:`MUJOCO_HARMLESS` messages and passes the rest on.

    Args:
        previous: the handler to pass them to; ``None``: ``warnings.warn`` a
            :class:`MujocoWarning`.
    """

    def handle(message: str) -> None:
        if message.startswith(MUJOCO_HARMLESS):
            return
        # An exception escaping into MuJoCo's C code aborts the process: never raise.
        try:
            if previous is not None:
                previous(message)
            else:
                warnings.warn(message, MujocoWarning, stacklevel=2)
        except Exception:  # e.g. warnings turned into errors (-W error)
            print(f"MuJoCo warning: {message}", file=sys.stderr)

    return handle

"""Which exceptions are the user's (one line, no traceback) and their exit statuses."""

from __future__ import annotations

import errno
from collections.abc import Iterator
from contextlib import contextmanager

#: OSErrors that are the machine's state, not a bug: reported in one line.
FULL_DISK = (errno.ENOSPC, errno.EDQUOT)


class UserError(Exception):
    """An error to report as one line on stderr.

    Args:
        message: the line, without the ``rtrl COMMAND: error:`` prefix.
        status: the exit status.
        label: the word before the message (``error``); empty for a plain report.
    """

    def __init__(self, message: str, status: int = 2, label: str = "error"):
        super().__init__(message)
        self.status, self.label = status, label


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn rtrl's user-facing exceptions into :class:`UserError`."""
    from rtrl.envs import EnvError
    from rtrl.training.checkpoint import CheckpointError
    from rtrl.training.config import DeviceError
    from rtrl.training.loop import StoppedNow, TrainingDiverged
    from rtrl.training.run_dir import RunDirError
    from rtrl.training.spec import SpecError

    try:
        yield
    except TrainingDiverged as error:
        raise UserError(str(error), status=3) from None
    except StoppedNow as stopped:  # a second Ctrl-C: as for the first, status 128 + SIGINT
        raise UserError(str(stopped), status=130, label="") from None
    except (
        EnvError,
        SpecError,
        RunDirError,
        CheckpointError,
        DeviceError,
        MemoryError,
    ) as error:
        raise UserError(str(error)) from None
    except OSError as error:
        if error.errno not in FULL_DISK:
            raise
        where = f" writing {error.filename!r}" if error.filename else ""
        raise UserError(
            f"{error.strerror}{where}; the last checkpoint is kept: free some space and run "
            "the same command again to resume"
        ) from None

"""Which exceptions are the user's (one line, no traceback) and their exit statuses."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager


class UserError(Exception):
    """An error to report as one line on stderr."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.status = status


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn rtrl's user-facing exceptions into :class:`UserError`."""
    from rtrl.envs import EnvError
    from rtrl.training.checkpoint import CheckpointError
    from rtrl.training.loop import TrainingDiverged
    from rtrl.training.run_dir import RunDirError
    from rtrl.training.spec import SpecError

    try:
        yield
    except TrainingDiverged as error:
        raise UserError(str(error), status=3) from None
    except (EnvError, SpecError, RunDirError, CheckpointError, MemoryError) as error:
        raise UserError(str(error)) from None

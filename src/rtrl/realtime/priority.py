"""Real-time scheduling for the loop's thread: Linux's ``SCHED_FIFO`` while an episode runs.

A thread under ``SCHED_FIFO`` runs as soon as it wakes, ahead of every normal thread, so
the loop's wake-up before a boundary no longer waits for a core that a learner, a sweep
or a kernel thread holds (docs/realtime.md, "Real-time priority"). Only the loop's thread
gets it, and only while :meth:`~rtrl.realtime.loop.RealTimeLoop.episode` runs: threads it
starts keep the normal policy (``SCHED_RESET_ON_FORK``), and the evaluations and
checkpoints between episodes run at the normal priority. Linux throttles real-time
threads to 95 % of each second (``/proc/sys/kernel/sched_rt_runtime_us``), so a loop that
never sleeps cannot freeze the machine.

Setting it needs root, ``CAP_SYS_NICE`` or an rtprio limit (``ulimit -r``, or
``/etc/security/limits.conf``) at least as high as the priority.

Example:
    >>> fifo_problem(None) is None
    True
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Literal

#: The priority ``auto`` picks: above every normal thread, below the 50 that drivers and
#: robot middleware (ROS 2's control loops, IRQ threads) usually take.
AUTO_PRIORITY = 10
HOW = "root, CAP_SYS_NICE or an rtprio limit (ulimit -r)"


def fifo_problem(priority: int | None) -> str | None:
    """Why the calling thread cannot run under ``SCHED_FIFO`` at ``priority`` (None: it can,
    or no priority is asked for). Tries it, and restores the thread's policy."""
    if priority is None:
        return None
    if not hasattr(os, "SCHED_FIFO") or not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO is not available on this system (Linux only)"
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not low <= priority <= high:
        return f"a SCHED_FIFO priority is from {low} to {high}, got {priority}"
    try:
        with fifo(priority):
            pass
    except PermissionError:
        return f"SCHED_FIFO at priority {priority} needs {HOW}"
    return None


@contextlib.contextmanager
def fifo(priority: int | None) -> Iterator[None]:
    """The calling thread under ``SCHED_FIFO`` at ``priority`` inside the block (None: as it
    is); its policy is restored after. Threads started inside get the normal policy.

    Raises:
        PermissionError: not allowed (see :func:`fifo_problem`).
    """
    if priority is None:
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    flags = os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    os.sched_setscheduler(0, flags, os.sched_param(priority))
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


def parse(flag: int | str | None) -> int | Literal["auto", "off"]:
    """``--rt-priority``'s value: ``"auto"`` (also when not given), ``"off"``, or a number.

    Raises:
        ValueError: another word.
    """
    if flag is None or flag == "auto":
        return "auto"
    if flag == "off":
        return "off"
    if isinstance(flag, int):
        return flag
    if not flag.isdigit():
        raise ValueError(f"--rt-priority must be auto, off or 1-99, got {flag!r}")
    return int(flag)


def resolve(priority: int | str | None, wall: bool = True) -> tuple[int | None, str | None]:
    """``--rt-priority`` (``"auto"``, ``"off"``/None, or a number) as the priority to use
    and a note: ``auto`` is :data:`AUTO_PRIORITY` where allowed, else the normal policy with
    a note saying why. Off the wall clock (``wall`` False) nothing waits: None.

    Raises:
        ValueError: a number that cannot be used here, or another word.
    """
    if priority is None or not wall:
        return None, None
    priority = parse(priority)
    if priority == "off":
        return None, None
    if priority == "auto":
        problem = fifo_problem(AUTO_PRIORITY)
        if problem is None:
            return AUTO_PRIORITY, None
        return None, f"the loop runs at the normal priority: {problem}"
    problem = fifo_problem(priority)
    if problem is not None:
        raise ValueError(f"--rt-priority {priority}: {problem}")
    return priority, None

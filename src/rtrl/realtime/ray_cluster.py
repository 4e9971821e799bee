"""Joining a Ray cluster for the learner on another machine, and where it is placed."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any, NamedTuple


class RayPlacement(NamedTuple):
    """Where the learner runs: the cluster and the resources its actor asks for."""

    address: str | None
    """``ray.init``'s address (None: ``RAY_ADDRESS``, else the cluster ``ray start`` runs on
    this machine, else a new Ray instance here)."""
    resources: Mapping[str, float]
    """e.g. ``{"GPU": 1}`` or ``{"gpu_box": 1}``; ``CPU`` and ``GPU`` are Ray's own."""


def join(placement: RayPlacement) -> tuple[Any, bool]:
    """Ray, joined to ``placement.address`` (or the instance already joined), and whether
    this call joined it; refuses resources that no node of the cluster offers."""
    try:
        import ray
    except ImportError:
        raise ConnectionError("--learner ray needs Ray: pip install 'rtrl[ray]'") from None
    owner = not ray.is_initialized()
    if owner:
        init_ray(ray, placement.address, ConnectionError)
    offered = ray.cluster_resources()
    short = {k: v for k, v in placement.resources.items() if offered.get(k, 0.0) < v}
    if short:
        if owner:
            ray.shutdown()
        wanted = ", ".join(f"{k}={v:g}" for k, v in short.items())
        skip = ("node:", "memory", "object_store_memory")
        has = ", ".join(f"{k}={v:g}" for k, v in sorted(offered.items()) if not k.startswith(skip))
        raise ValueError(f"no node of the Ray cluster offers {wanted} (it offers {has})")
    return ray, owner


def init_ray(ray: Any, address: str | None, error: type[Exception]) -> None:
    """``ray.init`` as rtrl joins Ray (the learner here, sweeps' Ray backend): no dashboard
    for a local instance (its package is an extra of Ray), no worker output on the driver
    (each run's is in its own log), warnings only; a failure is raised as ``error``, in one
    line."""
    try:
        ray.init(
            address=address,
            include_dashboard=False if address is None else None,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
    except (ConnectionError, RuntimeError, ValueError) as failure:
        where = f"join Ray at {address!r}" if address else "start or join a local Ray instance"
        raise error(f"cannot {where}: {one_line(failure)}") from None


def one_line(error: BaseException, limit: int = 120) -> str:
    """The first line of ``error``'s message, at most ``limit`` characters."""
    lines = str(error).strip().splitlines()
    text = lines[0] if lines else type(error).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"

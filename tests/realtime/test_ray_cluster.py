"""Joining Ray (``rtrl.realtime.ray_cluster.init_ray``), shared by the learner on Ray and
sweeps' Ray backend: the settings it passes and its one-line failures."""

from __future__ import annotations

import logging
from typing import Any

import pytest

from rtrl.experiments.backends import BackendError
from rtrl.experiments.ray_backend import _init
from rtrl.realtime.ray_cluster import init_ray


class FakeRay:
    def __init__(self, failure: Exception | None = None) -> None:
        self.failure, self.kwargs = failure, {}

    def init(self, **kwargs: Any) -> None:
        self.kwargs = kwargs
        if self.failure is not None:
            raise self.failure


def test_a_local_instance_has_no_dashboard_and_no_worker_output() -> None:
    ray = FakeRay()
    init_ray(ray, None, ConnectionError)
    assert ray.kwargs == {
        "address": None,
        "include_dashboard": False,
        "log_to_driver": False,
        "logging_level": logging.WARNING,
    }
    init_ray(ray, "10.0.0.2:6379", ConnectionError)
    assert ray.kwargs["include_dashboard"] is None  # the cluster's own setting


@pytest.mark.parametrize(
    ("address", "where"),
    [("10.0.0.2:6379", "join Ray at '10.0.0.2:6379'"), (None, "local Ray instance")],
)
def test_a_failure_is_one_line_of_the_callers_error_type(address: str | None, where: str) -> None:
    ray = FakeRay(ConnectionError("refused\nsecond line of the traceback"))
    with pytest.raises(ConnectionError, match=where) as caught:
        init_ray(ray, address, ConnectionError)
    assert "\n" not in str(caught.value)
    with pytest.raises(BackendError, match=r"cannot .*: refused$"):
        _init(FakeRay(RuntimeError("refused")), address)

"""Fixtures for the agent tests (helpers live in ``agent_testlib``)."""

from __future__ import annotations

import pytest

from rtrl.buffers.batch import Batch
from tests.agents.agent_testlib import make_batch


@pytest.fixture
def batch() -> Batch:
    """Seven random transitions on the tiny RTMDP observation (``s ⊕ a``, 3 + 2)."""
    return make_batch()

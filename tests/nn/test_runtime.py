"""The allocator setting: applied on glibc, harmless everywhere."""

from __future__ import annotations

import sys

import pytest

from rtrl.nn.runtime import keep_freed_memory


def test_keep_freed_memory_reports_whether_it_applied() -> None:
    applied = keep_freed_memory()
    assert isinstance(applied, bool)
    if not sys.platform.startswith("linux"):
        assert not applied


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
def test_is_idempotent_on_linux() -> None:
    assert keep_freed_memory() == keep_freed_memory()

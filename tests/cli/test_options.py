"""Config dataclasses become flat kebab-case flags with their docstrings as help."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest

from rtrl.cli.options import add_config_flags, explicit_fields, field_docs


@dataclass(frozen=True)
class Base:
    shared: int = 1
    """Shared by both configs."""


@dataclass(frozen=True)
class First(Base):
    id: str = "x"
    """An id."""
    rate: float = 0.5
    """A rate."""
    sizes: tuple[int, ...] = (4, 4)
    """Widths."""
    flag: bool = True
    """A switch."""
    limit: int | None = None
    """A limit."""


@dataclass(frozen=True)
class Second:
    shared: int = 2
    """Also here."""


def parser_with_flags() -> tuple[argparse.ArgumentParser, dict[str, list[tuple[str, str]]]]:
    parser = argparse.ArgumentParser(exit_on_error=False)
    return parser, add_config_flags(parser, [("first", First), ("second", Second)])


def test_field_docs_include_inherited_fields() -> None:
    assert field_docs(First) == {
        "shared": "Shared by both configs.",
        "id": "An id.",
        "rate": "A rate.",
        "sizes": "Widths.",
        "flag": "A switch.",
        "limit": "A limit.",
    }


def test_only_explicit_flags_are_returned_with_their_types() -> None:
    parser, owners = parser_with_flags()
    args = parser.parse_args(["--rate", "0.25", "--sizes", "8", "16", "--no-flag"])
    assert explicit_fields(args, owners, "first") == {
        "rate": 0.25,
        "sizes": (8, 16),
        "flag": False,
    }
    assert explicit_fields(args, owners, "second") == {}


def test_optional_and_shared_flags() -> None:
    parser, owners = parser_with_flags()
    args = parser.parse_args(["--limit", "none", "--shared", "7"])
    assert explicit_fields(args, owners, "first") == {"limit": None, "shared": 7}
    assert explicit_fields(args, owners, "second") == {"shared": 7}
    assert "one flag for first.shared and second.shared" in " ".join(parser.format_help().split())
    args = parser.parse_args(["--limit", "3"])
    assert explicit_fields(args, owners, "first") == {"limit": 3}


def test_wrong_type_is_an_argparse_error() -> None:
    parser, _ = parser_with_flags()
    with pytest.raises(argparse.ArgumentError, match="invalid float value: 'fast'"):
        parser.parse_args(["--rate", "fast"])

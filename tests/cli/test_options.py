"""Config dataclasses become flat kebab-case flags with their docstrings as help."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any

import pytest

from rtrl.cli.options import add_config_flags, explicit_fields, field_docs, with_flag_names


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


@dataclass(frozen=True)
class WithDicts:
    kwargs: dict[str, Any] | None = None
    """Constructor arguments."""
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Always a dict."""
    batch_size: int = 2
    """A size."""


def test_dict_fields_take_a_json_object() -> None:
    parser = argparse.ArgumentParser(exit_on_error=False)
    owners = add_config_flags(parser, [("d", WithDicts)])
    args = parser.parse_args(["--kwargs", '{"continuous": true, "n": [1, 2]}', "--options", "{}"])
    assert explicit_fields(args, owners, "d") == {
        "kwargs": {"continuous": True, "n": [1, 2]},
        "options": {},
    }
    assert explicit_fields(parser.parse_args(["--kwargs", "none"]), owners, "d") == {"kwargs": None}
    for text, error in [("[1, 2]", "expected a JSON object"), ("{nope", "invalid JSON")]:
        with pytest.raises(argparse.ArgumentError, match=f"argument --kwargs: {error}"):
            parser.parse_args(["--kwargs", text])


def test_validation_messages_name_flags() -> None:
    assert with_flag_names("batch_size must be a positive integer, got 0", WithDicts) == (
        "--batch-size must be a positive integer, got 0"
    )
    assert with_flag_names("invalid WithDicts: kwargs={}; options must be set", WithDicts) == (
        "invalid WithDicts: --kwargs={}; --options must be set"
    )
    # a one-word field name that is not the subject of the message stays a word
    assert with_flag_names("the options of the env", WithDicts) == "the options of the env"
    assert with_flag_names("id must be set", First) == "--id must be set"

"""Config dataclasses as flat kebab-case argparse flags (field docstrings become ``--help``).

Every field of every config becomes ``--field-name``; ``EnvConfig.id`` is ``--env``. A name
shared by several configs is one flag that sets all of them (its help says so). Booleans
get ``--flag/--no-flag``. Defaults are left out of the namespace, so the caller can tell
explicit flags from defaults and layer them over a preset.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import textwrap
import types
import typing
from collections.abc import Sequence
from functools import cache
from typing import Any

#: Flag names that differ from the field name: (config class name, field) -> flag.
RENAMED = {("EnvConfig", "id"): "env"}


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (and its bases): the string right after a field."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):  # subclasses override the docs of their bases
        if dataclasses.is_dataclass(klass):
            docs.update(_own_field_docs(klass))
    return docs


def _own_field_docs(cls: type) -> dict[str, str]:
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for node, following in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def flag_name(cls: type, name: str) -> str:
    return RENAMED.get((cls.__name__, name), name).replace("_", "-")


def _optional_parser(inner: type) -> Any:
    def parse(text: str) -> Any:
        return None if text.lower() in ("none", "null") else inner(text)

    parse.__name__ = inner.__name__  # argparse names the type in its error message
    return parse


def _argument_kwargs(annotation: Any) -> dict[str, Any]:
    """argparse keyword arguments for one field type."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is bool:
        return {"action": argparse.BooleanOptionalAction}
    if origin is typing.Literal:
        return {"choices": list(args), "type": type(args[0])}
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        inner = next(a for a in args if a is not type(None))
        return {"type": _optional_parser(inner), "metavar": inner.__name__.upper() + "|none"}
    if origin is tuple:
        return {"type": args[0], "nargs": "+"}
    return {"type": annotation}


def add_config_flags(
    parser: argparse.ArgumentParser, configs: Sequence[tuple[str, type]]
) -> dict[str, list[tuple[str, str]]]:
    """Add one flag per field of each ``(label, dataclass)``; return flag -> [(label, field)]."""
    owners: dict[str, list[tuple[str, str]]] = {}
    first: dict[str, tuple[type, dataclasses.Field[Any]]] = {}
    for label, cls in configs:
        for f in dataclasses.fields(cls):
            flag = flag_name(cls, f.name)
            owners.setdefault(flag, []).append((label, f.name))
            first.setdefault(flag, (cls, f))
    for flag, (cls, f) in first.items():
        hints = typing.get_type_hints(cls)
        default = f.default if f.default is not dataclasses.MISSING else None
        help_text = field_docs(cls).get(f.name, "")
        if len(owners[flag]) > 1:
            shared = " and ".join(f"{label}.{name}" for label, name in owners[flag])
            help_text += f" (one flag for {shared})"
        if isinstance(default, tuple):
            default = " ".join(map(str, default))
        parser.add_argument(
            f"--{flag}",
            dest=flag.replace("-", "_"),
            default=argparse.SUPPRESS,
            help=f"{help_text} [default: {default}]",
            **_argument_kwargs(hints[f.name]),
        )
    return owners


def explicit_fields(
    namespace: argparse.Namespace, owners: dict[str, list[tuple[str, str]]], label: str
) -> dict[str, Any]:
    """Fields of config ``label`` that were given explicitly on the command line."""
    values: dict[str, Any] = {}
    for flag, targets in owners.items():
        dest = flag.replace("-", "_")
        if not hasattr(namespace, dest):
            continue
        value = getattr(namespace, dest)
        for target_label, name in targets:
            if target_label == label:
                values[name] = tuple(value) if isinstance(value, list) else value
    return values

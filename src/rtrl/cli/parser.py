"""The argument parser of every ``rtrl`` command: one-line errors, answered where they occur.

argparse prints the whole usage before an error and reports an unknown flag at the top
level (``rtrl: error: unrecognized arguments``), whichever subcommand it was given to. This
parser prints one line, names the subcommand (``rtrl train sac: error: ...``) and suggests
the flags closest to an unknown one.
"""

from __future__ import annotations

import argparse
import difflib
import textwrap
from collections.abc import Sequence
from typing import Any, NoReturn


class Parser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose errors are one line on stderr (status 2).

    Subparsers are of the same class, so each (sub)command reports the arguments it does
    not know itself, with close matches among its own flags.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        parsed, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(self.unrecognized(extras))
        return parsed, extras

    def unrecognized(self, extras: Sequence[str]) -> str:
        """``unrecognized argument --lrr; did you mean --lr?`` for the leftovers of a parse."""
        flags = [arg.split("=", 1)[0] for arg in extras if arg.startswith("-")]
        shown = flags or list(extras)  # the values of unknown flags are left out
        noun = "argument" if len(shown) == 1 else "arguments"
        message = f"unrecognized {noun} {', '.join(shown)}"
        known = [s for s in self._option_string_actions if s.startswith("--")]
        close = [m for f in flags for m in difflib.get_close_matches(f, known, n=3, cutoff=0.6)]
        if close:
            return f"{message}; did you mean {' or '.join(dict.fromkeys(close))}?"
        return f"{message} (see {self.prog} --help)"

    def error(self, message: str) -> NoReturn:
        if message.startswith("the following arguments are required"):
            message += f" (see {self.prog} --help)"
        self.exit(2, f"{self.prog}: error: {message}\n")


class HelpFormatter(argparse.HelpFormatter):
    """Flag help wrapped at spaces only, never inside a flag name (``--no-auto-entropy``)."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


class RawDescriptionHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """:class:`HelpFormatter` that prints descriptions and epilogs as written."""

"""``python -m rtrl`` is the ``rtrl`` command."""

from __future__ import annotations

import sys

from rtrl.cli import main

if __name__ == "__main__":
    sys.exit(main())

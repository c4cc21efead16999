"""The ``neuflow`` command line: a thin layer over the library's typed functions.

Each subcommand lives in its own module of this package, which defines
``register(subparsers)``; the module adds its parser and sets ``func`` to a
callable taking the parsed namespace and returning an exit code. The namespace
never travels further than that callable: it converts the arguments into typed
library calls.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from ..errors import NeuFlowError

# Subcommand modules, in the order ``neuflow --help`` lists them.
_COMMANDS = ("demo", "infer", "export", "data", "eval", "submit", "bench", "train", "weights")


def positive_int(text: str) -> int:
    """argparse type for counts such as ``--threads``: a whole number >= 1 (a one-line usage error otherwise)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="neuflow",
        description="NeuFlow v1 optical flow: inference, training, evaluation, benchmarks, export.",
    )
    parser.add_argument("--version", action="version", version=f"neuflow {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in _COMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``neuflow`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except NeuFlowError as exc:
        print(f"neuflow {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"neuflow {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # disk full, permission denied, ... outside our own checks
        print(f"neuflow {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except MemoryError:  # anywhere, e.g. a huge input that passed every size check: one line, not a traceback
        print(f"neuflow {args.command}: error: out of memory (MemoryError); use smaller inputs (e.g. --max-side) "
              "or a machine with more memory", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Argument types the subcommands share (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse


def size_arg(text: str) -> tuple[int, int]:
    """``"384x512"`` -> ``(384, 512)``: an image size as height x width."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 384x512, got {text!r}") from None
    return h, w

"""Argument types the subcommands share (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse

from ..pretrained import list_weights


def size_arg(text: str) -> tuple[int, int]:
    """``"384x512"`` -> ``(384, 512)``: an image size as height x width."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 384x512, got {text!r}") from None
    return h, w


def add_weights_arg(parser: argparse.ArgumentParser | argparse._ArgumentGroup, *,
                    default_text: str = "the bundled weights") -> None:
    """``--weights``: a checkpoint path or a registry name (the names come from :mod:`neuflow.pretrained`)."""
    parser.add_argument("--weights", default=None,
                        help=f"checkpoint path (official .pth, project file, ptlflow .ckpt) or weights name: "
                             f"{', '.join(list_weights())} (default: {default_text}; see neuflow weights list)")

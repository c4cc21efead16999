"""Replicate padding to a multiple of 16 and the matching crop (the official ``InputPadder``)."""

from __future__ import annotations

from dataclasses import dataclass

import torch.nn.functional as F
from torch import Tensor

from ..options import PADDINGS, PadMode, check_choice


@dataclass(frozen=True)
class Padding:
    """Pixels added on each side: ``(left, right, top, bottom)``."""

    left: int
    right: int
    top: int
    bottom: int

    @classmethod
    def for_size(cls, height: int, width: int, *, mode: PadMode = "sintel", divisor: int = 16) -> "Padding":
        """Padding that brings ``height x width`` to the next multiple of ``divisor``.

        ``"sintel"`` splits it evenly with the odd pixel at the bottom/right; ``"kitti"``
        splits the width evenly and puts all height padding at the bottom.

        Raises:
            InputError: ``mode`` is not one of :data:`neuflow.options.PADDINGS`.
        """
        check_choice("padding mode", mode, PADDINGS)
        ph = (-height) % divisor
        pw = (-width) % divisor
        left, right = pw // 2, pw - pw // 2
        if mode == "sintel":
            return cls(left, right, ph // 2, ph - ph // 2)
        return cls(left, right, 0, ph)

    @property
    def is_zero(self) -> bool:
        return not (self.left or self.right or self.top or self.bottom)

    def pad(self, x: Tensor) -> Tensor:
        """``[B, C, H, W] -> [B, C, H + top + bottom, W + left + right]``, edge-replicated."""
        if self.is_zero:
            return x
        return F.pad(x, (self.left, self.right, self.top, self.bottom), mode="replicate")

    def crop(self, x: Tensor) -> Tensor:
        """Undo :meth:`pad` on a full-resolution map ``[B, C, H', W']``."""
        if self.is_zero:
            return x
        h, w = x.shape[-2:]
        return x[..., self.top:h - self.bottom, self.left:w - self.right]

"""Learning-rate schedules as pure functions of the step (so resuming only needs the step)."""

from __future__ import annotations

import math

import torch

from .config import ScheduleConfig


def lr_factor(step: int, cfg: ScheduleConfig, *, max_steps: int, val_every: int) -> float:
    """Multiplier of the base learning rate at optimisation step ``step`` (0-based).

    * ``"onecycle"``: linear warm-up from ``warmup_start`` to 1 over ``warmup_steps``, then cosine
      annealing from 1 to ``final`` at ``max_steps``.
    * ``"step"``: the official v1 rule, ``decay ** (validations // decay_every_validations)`` where
      ``validations = step // val_every`` (x0.7 every 20 validations).
    * ``"constant"``: 1.

    Example:
        >>> cfg = ScheduleConfig(kind="step")
        >>> [lr_factor(step, cfg, max_steps=10**6, val_every=2000) for step in (39_999, 40_000)]
        [1.0, 0.7]
    """
    if cfg.kind == "constant":
        return 1.0
    if cfg.kind == "step":
        return cfg.decay ** ((step // val_every) // cfg.decay_every_validations)
    warmup = min(cfg.warmup_steps, max_steps - 1)
    if step < warmup:
        return cfg.warmup_start + (1.0 - cfg.warmup_start) * step / warmup
    progress = min(1.0, (step - warmup) / max(1, max_steps - warmup))
    return cfg.final + (1.0 - cfg.final) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: ScheduleConfig, *, max_steps: int,
                    val_every: int) -> torch.optim.lr_scheduler.LambdaLR:
    """A ``LambdaLR`` following :func:`lr_factor` (its state dict holds only the step)."""
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: lr_factor(step, cfg, max_steps=max_steps, val_every=val_every))

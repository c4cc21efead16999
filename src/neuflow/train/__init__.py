"""Training: typed configuration, the official loss, schedules, checkpoints and the fit loop.

Example:
    >>> from neuflow.train import fit, load_config
    >>> result = fit(load_config("configs/synthetic.yaml", ["max_steps=100"]))  # doctest: +SKIP
"""

from .config import TrainConfig, config_from_dict, config_to_dict, load_config, save_config
from .fit import FitResult, fit
from .loss import flow_loss
from .schedule import lr_factor

__all__ = ["FitResult", "TrainConfig", "config_from_dict", "config_to_dict", "fit", "flow_loss", "load_config",
           "lr_factor", "save_config"]

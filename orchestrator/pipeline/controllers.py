"""The inner loop's controllers, built the same way for the run, the plant check and ``track``."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings

from .identification import default_cache_dir
from .planning import plant_bounds

__all__ = ["inner_controller", "EXPLICIT_SETTINGS"]


#: The explicit MPC's settings (N = 4, Nc = 2: every law of the paper's cases offline within a
#: minute; on the paper's runs its on-spec amounts are within 0.1 % of FastMPC's at N = 20).
EXPLICIT_SETTINGS = MPCSettings(horizon=4, control_horizon=2)


def inner_controller(kind: str, scenario, model, *, cache_dir=None, estimator: bool = False):
    """The inner loop's MPC (``"fast"`` or ``"explicit"``), the plant's bounds narrowed to the PWA model's domain.

    The explicit MPC's laws are all solved (or loaded from `cache_dir`, default the PWA
    cache's ``explicit`` folder) here, before any loop.  With `estimator` its d_hat is the state
    estimator's (``bias_gain`` 0: the controller's own bias estimate is off).
    """
    limits = plant_bounds(scenario.plant, model)
    bounds = (model.discretize(scenario.control.sample_time), limits.x, limits.u, limits.du_max)
    settings = replace(scenario.control.mpc, bias_gain=0.0) if estimator else scenario.control.mpc
    if kind == "explicit":
        controller = ExplicitMPC(*bounds, replace(EXPLICIT_SETTINGS, bias_gain=settings.bias_gain))
        controller.prepare(cache_dir=Path(cache_dir or default_cache_dir()) / "explicit", workers=os.cpu_count() or 1)
        return controller
    controller = FastMPC(*bounds, settings)
    controller.prepare()
    return controller

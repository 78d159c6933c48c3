"""State estimation for the inner loop: offset-free Kalman filtering on the PWA model."""

from .kalman import (KalmanTuning, KeptSteps, PiecewiseKalman, Sensor, disturbance_directions, undetectable,
                     unseen_modes)
from .smoother import FixedLagSmoother

__all__ = ["KalmanTuning", "KeptSteps", "PiecewiseKalman", "Sensor", "FixedLagSmoother", "disturbance_directions",
           "undetectable", "unseen_modes"]

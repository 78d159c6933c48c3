"""State estimation for the inner loop: offset-free Kalman filtering on the PWA model."""

from .kalman import KalmanTuning, PiecewiseKalman, Sensor, disturbance_directions, unobserved

__all__ = ["KalmanTuning", "PiecewiseKalman", "Sensor", "disturbance_directions", "unobserved"]

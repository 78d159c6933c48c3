"""Small PWA models written out for the unit tests of the controllers and the MILPs' encodings."""

import numpy as np

from solvers.pwa import PWAModel


def two_piece_tank() -> PWAModel:
    """dx/dt = -x + u on x in [0, 1] and -2 x + u + 1 on x in [1, 2] (continuous at x = 1), u in [0, 2]."""
    coefficients = np.array([[[-1.0, 1.0, 0.0]], [[-2.0, 1.0, 1.0]]])
    return PWAModel(bounds=np.array([[0.0, 2.0], [0.0, 2.0]]), partitioned=(0,),
                    breakpoints=(np.array([0.0, 1.0, 2.0]),), coefficients=coefficients, input_names=("x", "u"),
                    output_names=("der(x)",), n_states=1)


def two_state_mixer() -> PWAModel:
    """Two states and two inputs on one piece: dx1/dt = -x1 + 0.5 x2 + u1, dx2/dt = -0.5 x2 + u2 + 0.1."""
    coefficients = np.array([[[-1.0, 0.5, 1.0, 0.0, 0.0], [0.0, -0.5, 0.0, 1.0, 0.1]]])
    return PWAModel(bounds=np.array([[0.0, 4.0], [0.0, 4.0], [0.0, 2.0], [0.0, 2.0]]), partitioned=(0,),
                    breakpoints=(np.array([0.0, 4.0]),), coefficients=coefficients,
                    input_names=("x1", "x2", "u1", "u2"), output_names=("der(x1)", "der(x2)"), n_states=2)

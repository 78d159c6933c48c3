"""Reference right-hand sides of the paper's plants, written in Python independently of the C models."""

import numpy as np


def siso_rhs(x, u, d=0.0, V=5000.0, k=2.0, C_0=1.0):
    """Eq. 55, written independently of the C model."""
    return np.array([u[0] / V * (C_0 - x[0]) - k * x[0] ** 3 + d])


def mimo_rhs(x, u, k=25.4, C_a0=4.0, T_l0=283.0, T_c0=273.0):
    """Eqs. 58-59 with Table 5's data, written independently of the C model (feeds as arguments)."""
    C_b, T = x
    F_l, F_c = u
    V, rho, Cp, rho_c, Cp_c, H = 24.0, 800.0, 3.0, 1000.0, 4.19, 70000.0
    T_c = 303.0
    dC = k * (C_a0 - C_b) - F_l / V * C_b
    dT = (F_l * rho * Cp * (T_l0 - T) + F_c * rho_c * Cp_c * (T_c0 - T_c) + V * k * (C_a0 - C_b) * H) / (V * rho * Cp)
    return np.array([dC, dT])


def exact_input(controller, x, u_prev, reference):
    """The input of the controller's step QP (``FastMPC.step_qp``) solved by quadprog: Goldfarb-Idnani's dual
    active-set method, exact, and an implementation independent of DAQP and PIQP."""
    import quadprog

    qp = controller.step_qp(x, u_prev, reference)
    A, b = qp.inequalities()
    return controller.input_from(quadprog.solve_qp(qp.P, -qp.c, -A.T, -b)[0], u_prev)

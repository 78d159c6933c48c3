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


#: Van de Vusse CSTR with jacket (Klatt & Engell 1998), as tests/data/vdv_cstr_fmi2.py writes it.
VDV = dict(k10=1.287e12, k20=1.287e12, k30=9.043e9, E1=9758.3, E2=9758.3, E3=8560.0, H_AB=4.2, H_BC=-11.0,
           H_AD=-41.85, rho=0.9342, Cp=3.01, k_w=4032.0, A_R=0.215, V_R=10.0, m_K=5.0, Cp_K=2.0, C_a0=5.1, T_in=104.9)


def vdv_rhs(z):
    """dx/dt of the Van de Vusse CSTR at rows z = (C_a, C_b, T_R, T_K, F, Q_dot), written out independently."""
    p = VDV
    C_a, C_b, T_R, T_K, F, Q = np.asarray(z, dtype=float).T
    kelvin = T_R + 273.15
    k1, k2, k3 = (p["k10"] * np.exp(-p["E1"] / kelvin), p["k20"] * np.exp(-p["E2"] / kelvin),
                  p["k30"] * np.exp(-p["E3"] / kelvin))
    return np.column_stack([
        F * (p["C_a0"] - C_a) - k1 * C_a - k3 * C_a ** 2,
        -F * C_b + k1 * C_a - k2 * C_b,
        F * (p["T_in"] - T_R) + p["k_w"] * p["A_R"] / (p["rho"] * p["Cp"] * p["V_R"]) * (T_K - T_R)
        - (k1 * C_a * p["H_AB"] + k2 * C_b * p["H_BC"] + k3 * C_a ** 2 * p["H_AD"]) / (p["rho"] * p["Cp"]),
        (Q + p["k_w"] * p["A_R"] * (T_R - T_K)) / (p["m_K"] * p["Cp_K"])])


#: Isothermal MMA polymerization CSTR (Maner et al. 1996), as tests/data/polymer_cstr_fmi2.py writes it.
POLYMER = dict(k_p=2.4952e6, k_fm=2.4522e3, k_I=1.0225e-1, k_Td=1.0930e11, k_Tc=1.3281e10, f_star=0.58, F=1.0, V=0.1,
               M_m=100.12, C_m_in=6.0, C_I_in=8.0)


def polymer_rhs(x, F_I):
    """dx/dt of the polymerization CSTR at x = (C_m, C_I, D0, D1) under the initiator flow F_I, written out
    independently (the live radicals' concentration P0 from the quasi-steady-state assumption)."""
    p = POLYMER
    C_m, C_I, D0, D1 = x
    P0 = np.sqrt(2 * p["f_star"] * C_I * p["k_I"] / (p["k_Td"] + p["k_Tc"]))
    return np.array([-(p["k_p"] + p["k_fm"]) * C_m * P0 + p["F"] * (p["C_m_in"] - C_m) / p["V"],
                     -p["k_I"] * C_I + (F_I * p["C_I_in"] - p["F"] * C_I) / p["V"],
                     (0.5 * p["k_Tc"] + p["k_Td"]) * P0 ** 2 + p["k_fm"] * C_m * P0 - p["F"] * D0 / p["V"],
                     p["M_m"] * (p["k_p"] + p["k_fm"]) * C_m * P0 - p["F"] * D1 / p["V"]])

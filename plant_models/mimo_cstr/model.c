/*
 * MIMO CSTR, first-order reaction A -> B with a cooling jacket
 * (Zhuge & Ierapetritou 2015, eqs. 58-59, Table 5; Camacho & Bordons specification):
 *
 *     dC_b/dt = k (C_a0 - C_b) - F_l/V C_b + d_C_b
 *     dT_l/dt = [F_l rho Cp (T_l0 - T_l) + F_c rho_c Cp_c (T_c0 - T_c)
 *                + V k (C_a0 - C_b) H] / (V rho Cp) + d_T_l
 *
 * Time is in hours, concentrations in mol/L (= kmol/m^3), flows in m^3/h.  d_C_b and d_T_l
 * are additive disturbances on the derivatives.  The default k = 25.4 1/h (Table 5 prints
 * 26) makes the three steady states of Table 4 equilibria; see the project's docs.
 */
#include "model.h"

enum {
    VR_C_B, VR_T_L, VR_DER_C_B, VR_DER_T_L,
    VR_F_L, VR_F_C, VR_C_A0, VR_T_L0, VR_T_C0, VR_D_C_B, VR_D_T_L,
    VR_K, VR_H, VR_RHO, VR_RHO_C, VR_CP, VR_CP_C, VR_V, VR_T_C,
    N_VR
};

const char MODEL_GUID[] = "{9d3b7c14-6e2a-4f08-b7c5-4d494d4f4353}";

const VariableInfo MODEL_VARIABLES[N_VR] = {
    [VR_C_B] = {"C_b", KIND_STATE, 1.0, 1.0},
    [VR_T_L] = {"T_l", KIND_STATE, 290.0, 300.0},
    [VR_DER_C_B] = {"der(C_b)", KIND_DERIVATIVE, 0.0, 1.0},
    [VR_DER_T_L] = {"der(T_l)", KIND_DERIVATIVE, 0.0, 1.0},
    [VR_F_L] = {"F_l", KIND_INPUT, 1829.0, 1.0},
    [VR_F_C] = {"F_c", KIND_INPUT, 774.0, 1.0},
    [VR_C_A0] = {"C_a0", KIND_INPUT, 4.0, 1.0},
    [VR_T_L0] = {"T_l0", KIND_INPUT, 283.0, 1.0},
    [VR_T_C0] = {"T_c0", KIND_INPUT, 273.0, 1.0},
    [VR_D_C_B] = {"d_C_b", KIND_INPUT, 0.0, 1.0},
    [VR_D_T_L] = {"d_T_l", KIND_INPUT, 0.0, 1.0},
    [VR_K] = {"k", KIND_PARAMETER, 25.4, 1.0},
    [VR_H] = {"H", KIND_PARAMETER, 70000.0, 1.0},
    [VR_RHO] = {"rho", KIND_PARAMETER, 800.0, 1.0},
    [VR_RHO_C] = {"rho_c", KIND_PARAMETER, 1000.0, 1.0},
    [VR_CP] = {"Cp", KIND_PARAMETER, 3.0, 1.0},
    [VR_CP_C] = {"Cp_c", KIND_PARAMETER, 4.19, 1.0},
    [VR_V] = {"V", KIND_PARAMETER, 24.0, 1.0},
    [VR_T_C] = {"T_c", KIND_PARAMETER, 303.0, 1.0},
};
const size_t MODEL_N_VARIABLES = N_VR;
const size_t MODEL_N_STATES = 2;
const fmi2ValueReference MODEL_STATE_VR[] = {VR_C_B, VR_T_L};
const fmi2ValueReference MODEL_DERIVATIVE_VR[] = {VR_DER_C_B, VR_DER_T_L};

void model_derivatives(const double *r, const double *x, double *dx)
{
    const double c_b = x[0], t_l = x[1];
    const double v = r[VR_V], k = r[VR_K], f_l = r[VR_F_L], f_c = r[VR_F_C];
    const double reaction = k * (r[VR_C_A0] - c_b); /* mol/(L h) */
    const double heat_capacity = v * r[VR_RHO] * r[VR_CP]; /* kJ/K */
    const double heat_flow = f_l * r[VR_RHO] * r[VR_CP] * (r[VR_T_L0] - t_l)
                           + f_c * r[VR_RHO_C] * r[VR_CP_C] * (r[VR_T_C0] - r[VR_T_C])
                           + v * reaction * r[VR_H]; /* kJ/h */
    dx[0] = reaction - f_l / v * c_b + r[VR_D_C_B];
    dx[1] = heat_flow / heat_capacity + r[VR_D_T_L];
}

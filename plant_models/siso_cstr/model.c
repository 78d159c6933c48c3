/*
 * SISO isothermal CSTR, reaction 3R -> P with rate -r_R = k C_R^3
 * (Zhuge & Ierapetritou 2015, eqs. 55-56; data of Flores-Tlacuahuac & Grossmann 2006):
 *
 *     dC_R/dt = Q/V (C_0 - C_R) - k C_R^3 + d_C_R
 *
 * Time is in hours.  d_C_R is an additive disturbance on the derivative: holding it at
 * delta/h for one communication step of length h shifts C_R by about delta.
 */
#include "model.h"

enum { VR_C_R, VR_DER_C_R, VR_Q, VR_C_0, VR_D_C_R, VR_V, VR_K, N_VR };

const char MODEL_GUID[] = "{5f0c2a7e-1b9d-4c3e-9a51-51505f435354}";

const VariableInfo MODEL_VARIABLES[N_VR] = {
    [VR_C_R] = {"C_R", KIND_STATE, 0.5, 1.0},
    [VR_DER_C_R] = {"der(C_R)", KIND_DERIVATIVE, 0.0, 1.0},
    [VR_Q] = {"Q", KIND_INPUT, 2500.0, 1.0},
    [VR_C_0] = {"C_0", KIND_INPUT, 1.0, 1.0},
    [VR_D_C_R] = {"d_C_R", KIND_INPUT, 0.0, 1.0},
    [VR_V] = {"V", KIND_PARAMETER, 5000.0, 1.0},
    [VR_K] = {"k", KIND_PARAMETER, 2.0, 1.0},
};
const size_t MODEL_N_VARIABLES = N_VR;
const size_t MODEL_N_STATES = 1;
const fmi2ValueReference MODEL_STATE_VR[] = {VR_C_R};
const fmi2ValueReference MODEL_DERIVATIVE_VR[] = {VR_DER_C_R};

void model_derivatives(const double *r, const double *x, double *dx)
{
    const double c_r = x[0];
    dx[0] = r[VR_Q] / r[VR_V] * (r[VR_C_0] - c_r) - r[VR_K] * c_r * c_r * c_r + r[VR_D_C_R];
}

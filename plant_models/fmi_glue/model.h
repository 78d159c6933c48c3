/*
 * Contract between the shared FMI 2.0 glue (glue.c) and one plant's physics (model.c).
 *
 * A plant is a set of real variables indexed by value reference.  Each variable has a
 * kind; states are integrated by the glue and are also outputs; derivatives are computed
 * on demand by model_derivatives().  The model file defines the variable table, the GUID
 * and the right-hand side; everything else (FMI API, integrator, FMU state) is shared.
 */
#ifndef PLANT_MODEL_H
#define PLANT_MODEL_H

#include <stddef.h>
#include "fmi2Functions.h"

#define MAX_VARIABLES 32
#define MAX_STATES 8

typedef enum {
    KIND_STATE,       /* continuous state, causality output, initial exact            */
    KIND_DERIVATIVE,  /* time derivative of a state, computed (read only)             */
    KIND_INPUT,       /* input: settable at any time                                  */
    KIND_PARAMETER    /* fixed parameter: settable before initialization ends         */
} VariableKind;

typedef struct {
    const char *name;
    VariableKind kind;
    double start;
    double nominal;  /* scale of a state for the integrator's absolute tolerance */
} VariableInfo;

/* Defined once per plant in model.c. */
extern const char MODEL_GUID[];
extern const VariableInfo MODEL_VARIABLES[];        /* indexed by value reference */
extern const size_t MODEL_N_VARIABLES;
extern const size_t MODEL_N_STATES;
extern const fmi2ValueReference MODEL_STATE_VR[];     /* value reference of state i      */
extern const fmi2ValueReference MODEL_DERIVATIVE_VR[]; /* value reference of der(state i) */

/*
 * Right-hand side dx = f(x, r): r holds every variable by value reference (inputs and
 * parameters are read from it), x the state vector at which to evaluate (it may differ
 * from the states stored in r, e.g. at an integrator stage).
 */
void model_derivatives(const double *r, const double *x, double *dx);

#endif

/*
 * Shared FMI 2.0 glue for the project's plants: Co-Simulation and Model Exchange,
 * FMU state get/set/serialize, and the co-simulation integrator.
 *
 * Integrator (fmi2DoStep): explicit Runge-Kutta Dormand-Prince 5(4) with embedded error
 * estimate, FSAL, and step-size control on the mixed error norm
 *     err = rms_i( e_i / (rtol * (nominal_i + max(|x_i|, |x_i,new|))) ),
 * where rtol is the experiment tolerance (fmi2SetupExperiment; default 1e-8).  Internal
 * substeps are chosen by the controller, so a communication step longer than the plant's
 * time constants (the MIMO CSTR: ~35 s against a 72 s step) stays accurate and stable:
 * the step is cut until the error estimate is met, which keeps it inside the method's
 * stability region.  The last proposed internal step is part of the FMU state, so a
 * restored state reproduces a trajectory bit for bit.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"

#define DEFAULT_RTOL 1e-8
#define MAX_SUBSTEPS 100000
#define STATE_MAGIC 0x43535452u /* "CSTR" */

typedef enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEP, MODE_TERMINATED, MODE_ERROR } Mode;

typedef struct {
    unsigned magic;
    unsigned size;
    double r[MAX_VARIABLES];
    double time;
    double h_internal; /* last proposed internal step, 0 when unknown */
    double rtol;
    Mode mode;
} InstanceState;

typedef struct {
    InstanceState s;
    fmi2Type type;
    char *instance_name;
    fmi2CallbackFunctions cb;
    fmi2Boolean logging_on;
} ModelInstance;

/* ---------------------------------------------------------------- logging */

static void log_message(ModelInstance *m, fmi2Status status, const char *category, const char *fmt, ...)
{
    char buffer[512];
    va_list args;
    if (!m || !m->cb.logger) return;
    if (status == fmi2OK && !m->logging_on) return;
    va_start(args, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, args);
    va_end(args);
    /* The message is fully formatted here: pass it through "%s" so no '%' is re-read. */
    m->cb.logger(m->cb.componentEnvironment, m->instance_name, status, category, "%s", buffer);
}

static fmi2Status fail(ModelInstance *m, const char *fmt_function, const char *detail)
{
    log_message(m, fmi2Error, "logStatusError", "%s: %s", fmt_function, detail);
    return fmi2Error;
}

static int valid_vr(ModelInstance *m, const char *function, fmi2ValueReference vr)
{
    if (vr >= MODEL_N_VARIABLES) {
        log_message(m, fmi2Error, "logStatusError", "%s: unknown value reference %u", function, vr);
        return 0;
    }
    return 1;
}

/* ---------------------------------------------------------------- model evaluation */

static void state_vector(const ModelInstance *m, double *x)
{
    size_t i;
    for (i = 0; i < MODEL_N_STATES; i++) x[i] = m->s.r[MODEL_STATE_VR[i]];
}

static void store_state_vector(ModelInstance *m, const double *x)
{
    size_t i;
    for (i = 0; i < MODEL_N_STATES; i++) m->s.r[MODEL_STATE_VR[i]] = x[i];
}

static void update_derivatives(ModelInstance *m)
{
    double x[MAX_STATES], dx[MAX_STATES];
    size_t i;
    state_vector(m, x);
    model_derivatives(m->s.r, x, dx);
    for (i = 0; i < MODEL_N_STATES; i++) m->s.r[MODEL_DERIVATIVE_VR[i]] = dx[i];
}

/* ---------------------------------------------------------------- Dormand-Prince 5(4) */

static const double A21 = 1.0 / 5.0;
static const double A31 = 3.0 / 40.0, A32 = 9.0 / 40.0;
static const double A41 = 44.0 / 45.0, A42 = -56.0 / 15.0, A43 = 32.0 / 9.0;
static const double A51 = 19372.0 / 6561.0, A52 = -25360.0 / 2187.0, A53 = 64448.0 / 6561.0,
                    A54 = -212.0 / 729.0;
static const double A61 = 9017.0 / 3168.0, A62 = -355.0 / 33.0, A63 = 46732.0 / 5247.0, A64 = 49.0 / 176.0,
                    A65 = -5103.0 / 18656.0;
static const double B1 = 35.0 / 384.0, B3 = 500.0 / 1113.0, B4 = 125.0 / 192.0, B5 = -2187.0 / 6784.0,
                    B6 = 11.0 / 84.0;
/* error coefficients: b - b_hat */
static const double E1 = 71.0 / 57600.0, E3 = -71.0 / 16695.0, E4 = 71.0 / 1920.0, E5 = -17253.0 / 339200.0,
                    E6 = 22.0 / 525.0, E7 = -1.0 / 40.0;

/* One trial step of size h from x (with k1 = f(x)); writes x_new, k7 = f(x_new), returns the error norm. */
static double dopri_trial(const ModelInstance *m, const double *x, const double *k1, double h, double *x_new,
                          double *k7)
{
    double k2[MAX_STATES], k3[MAX_STATES], k4[MAX_STATES], k5[MAX_STATES], k6[MAX_STATES], y[MAX_STATES];
    const double *r = m->s.r;
    const size_t n = MODEL_N_STATES;
    double sum = 0.0;
    size_t i;

    for (i = 0; i < n; i++) y[i] = x[i] + h * A21 * k1[i];
    model_derivatives(r, y, k2);
    for (i = 0; i < n; i++) y[i] = x[i] + h * (A31 * k1[i] + A32 * k2[i]);
    model_derivatives(r, y, k3);
    for (i = 0; i < n; i++) y[i] = x[i] + h * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i]);
    model_derivatives(r, y, k4);
    for (i = 0; i < n; i++) y[i] = x[i] + h * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i]);
    model_derivatives(r, y, k5);
    for (i = 0; i < n; i++) y[i] = x[i] + h * (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i]);
    model_derivatives(r, y, k6);
    for (i = 0; i < n; i++) x_new[i] = x[i] + h * (B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i]);
    model_derivatives(r, x_new, k7);
    for (i = 0; i < n; i++) {
        const double e = h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]);
        const double nominal = MODEL_VARIABLES[MODEL_STATE_VR[i]].nominal;
        const double scale = m->s.rtol * (nominal + fmax(fabs(x[i]), fabs(x_new[i])));
        sum += (e / scale) * (e / scale);
    }
    return sqrt(sum / (double)n);
}

/* Integrate the states from t to t + h_total; returns fmi2Error with a logged reason on failure. */
static fmi2Status integrate(ModelInstance *m, double h_total)
{
    double x[MAX_STATES], x_new[MAX_STATES], k1[MAX_STATES], k7[MAX_STATES];
    const double t_end = m->s.time + h_total;
    double t = m->s.time;
    double h = m->s.h_internal > 0.0 ? m->s.h_internal : 0.1 * h_total;
    int substeps = 0;

    state_vector(m, x);
    model_derivatives(m->s.r, x, k1);
    while (t < t_end) {
        const double remaining = t_end - t;
        const int last = h >= remaining * (1.0 - 1e-12);
        const double h_try = last ? remaining : h;
        double err = dopri_trial(m, x, k1, h_try, x_new, k7);
        double factor;

        if (!isfinite(err)) {
            factor = 0.1;
        } else {
            factor = err > 0.0 ? 0.9 * pow(err, -0.2) : 5.0;
            factor = fmin(5.0, fmax(0.2, factor));
        }
        if (isfinite(err) && err <= 1.0) {
            t = last ? t_end : t + h_try;
            memcpy(x, x_new, sizeof x);
            memcpy(k1, k7, sizeof k1);
            if (!last || h_try * factor < h) h = h_try * factor; /* keep h after a truncated last step */
        } else {
            h = h_try * factor;
        }
        if (h < 1e-14 * fmax(1.0, fabs(t)) || ++substeps > MAX_SUBSTEPS) {
            log_message(m, fmi2Error, "logStatusError",
                        "fmi2DoStep: integration failed at t = %g (step size %g after %d substeps; "
                        "the states may be diverging)", t, h, substeps);
            return fmi2Error;
        }
    }
    store_state_vector(m, x);
    m->s.time = t_end;
    m->s.h_internal = h;
    return fmi2OK;
}

/* ---------------------------------------------------------------- common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    ((ModelInstance *)c)->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    ModelInstance *m;
    size_t i;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !instanceName || !fmuGUID) return NULL;
    if (strcmp(fmuGUID, MODEL_GUID) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmi2Instantiate: GUID %s does not match this binary's %s", fmuGUID, MODEL_GUID);
        return NULL;
    }
    m = (ModelInstance *)calloc(1, sizeof(ModelInstance));
    if (!m) return NULL;
    m->instance_name = (char *)malloc(strlen(instanceName) + 1);
    if (!m->instance_name) {
        free(m);
        return NULL;
    }
    strcpy(m->instance_name, instanceName);
    m->cb = *functions;
    m->type = fmuType;
    m->logging_on = loggingOn;
    m->s.magic = STATE_MAGIC;
    m->s.size = (unsigned)sizeof(InstanceState);
    m->s.rtol = DEFAULT_RTOL;
    for (i = 0; i < MODEL_N_VARIABLES; i++) m->s.r[i] = MODEL_VARIABLES[i].start;
    m->s.mode = MODE_INSTANTIATED;
    return m;
}

void fmi2FreeInstance(fmi2Component c)
{
    ModelInstance *m = (ModelInstance *)c;
    if (!m) return;
    free(m->instance_name);
    free(m);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ModelInstance *m = (ModelInstance *)c;
    (void)stopTimeDefined;
    (void)stopTime;
    if (m->s.mode != MODE_INSTANTIATED) return fail(m, "fmi2SetupExperiment", "only allowed after fmi2Instantiate");
    if (toleranceDefined) {
        if (!(tolerance > 0.0 && tolerance < 1.0)) return fail(m, "fmi2SetupExperiment", "tolerance must be in (0, 1)");
        m->s.rtol = tolerance;
    }
    m->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    ModelInstance *m = (ModelInstance *)c;
    if (m->s.mode != MODE_INSTANTIATED) return fail(m, "fmi2EnterInitializationMode", "not in instantiated mode");
    m->s.mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    ModelInstance *m = (ModelInstance *)c;
    if (m->s.mode != MODE_INITIALIZATION) return fail(m, "fmi2ExitInitializationMode", "not in initialization mode");
    m->s.mode = MODE_STEP;
    update_derivatives(m);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ((ModelInstance *)c)->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    ModelInstance *m = (ModelInstance *)c;
    size_t i;
    for (i = 0; i < MODEL_N_VARIABLES; i++) m->s.r[i] = MODEL_VARIABLES[i].start;
    m->s.time = 0.0;
    m->s.h_internal = 0.0;
    m->s.rtol = DEFAULT_RTOL;
    m->s.mode = MODE_INSTANTIATED;
    return fmi2OK;
}

/* ---------------------------------------------------------------- getting and setting values */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    ModelInstance *m = (ModelInstance *)c;
    size_t i;
    for (i = 0; i < nvr; i++) {
        if (!valid_vr(m, "fmi2GetReal", vr[i])) return fmi2Error;
        if (MODEL_VARIABLES[vr[i]].kind == KIND_DERIVATIVE) {
            update_derivatives(m);
            break;
        }
    }
    for (i = 0; i < nvr; i++) value[i] = m->s.r[vr[i]];
    return fmi2OK;
}

static fmi2Status check_settable(ModelInstance *m, fmi2ValueReference vr, double value)
{
    const VariableInfo *v;
    if (!valid_vr(m, "fmi2SetReal", vr)) return fmi2Error;
    v = &MODEL_VARIABLES[vr];
    if (!isfinite(value)) {
        log_message(m, fmi2Error, "logStatusError", "fmi2SetReal: %s = %g is not finite", v->name, value);
        return fmi2Error;
    }
    switch (v->kind) {
    case KIND_INPUT:
        return m->s.mode == MODE_TERMINATED ? fail(m, "fmi2SetReal", "instance is terminated") : fmi2OK;
    case KIND_DERIVATIVE:
        log_message(m, fmi2Error, "logStatusError", "fmi2SetReal: %s is computed and cannot be set", v->name);
        return fmi2Error;
    default: /* states and fixed parameters: only before initialization ends */
        if (m->s.mode == MODE_INSTANTIATED || m->s.mode == MODE_INITIALIZATION) return fmi2OK;
        /* Lenient beyond FMI 2.0: in Model Exchange a continuous state may also be set in
           continuous-time mode, with the effect of fmi2SetContinuousStates (CasADi's
           FmuFunction sets states this way). */
        if (v->kind == KIND_STATE && m->type == fmi2ModelExchange && m->s.mode == MODE_STEP) return fmi2OK;
        log_message(m, fmi2Error, "logStatusError",
                    "fmi2SetReal: %s can only be set before fmi2ExitInitializationMode", v->name);
        return fmi2Error;
    }
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    ModelInstance *m = (ModelInstance *)c;
    size_t i;
    for (i = 0; i < nvr; i++)
        if (check_settable(m, vr[i], value[i]) != fmi2OK) return fmi2Error;
    for (i = 0; i < nvr; i++) m->s.r[vr[i]] = value[i];
    return fmi2OK;
}

static fmi2Status no_variables(fmi2Component c, const char *function, size_t nvr)
{
    return nvr == 0 ? fmi2OK : fail((ModelInstance *)c, function, "this model has no variables of that type");
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    (void)vr;
    (void)value;
    return no_variables(c, "fmi2GetInteger", nvr);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    (void)vr;
    (void)value;
    return no_variables(c, "fmi2GetBoolean", nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    (void)vr;
    (void)value;
    return no_variables(c, "fmi2GetString", nvr);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    (void)vr;
    (void)value;
    return no_variables(c, "fmi2SetInteger", nvr);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    (void)vr;
    (void)value;
    return no_variables(c, "fmi2SetBoolean", nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    (void)vr;
    (void)value;
    return no_variables(c, "fmi2SetString", nvr);
}

/* ---------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    ModelInstance *m = (ModelInstance *)c;
    if (!*FMUstate) {
        *FMUstate = malloc(sizeof(InstanceState));
        if (!*FMUstate) return fail(m, "fmi2GetFMUstate", "out of memory");
    }
    memcpy(*FMUstate, &m->s, sizeof(InstanceState));
    return fmi2OK;
}

static fmi2Status restore(ModelInstance *m, const char *function, const void *data, size_t size)
{
    InstanceState s;
    if (size != sizeof(InstanceState)) return fail(m, function, "state has the wrong size");
    memcpy(&s, data, sizeof s);
    if (s.magic != STATE_MAGIC || s.size != sizeof(InstanceState)) return fail(m, function, "not a state of this FMU");
    m->s = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    if (!FMUstate) return fail((ModelInstance *)c, "fmi2SetFMUstate", "null state");
    return restore((ModelInstance *)c, "fmi2SetFMUstate", FMUstate, sizeof(InstanceState));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    (void)c;
    if (FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)c;
    (void)FMUstate;
    *size = sizeof(InstanceState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    if (size < sizeof(InstanceState)) return fail((ModelInstance *)c, "fmi2SerializeFMUstate", "buffer too small");
    memcpy(serializedState, FMUstate, sizeof(InstanceState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    ModelInstance *m = (ModelInstance *)c;
    InstanceState current = m->s;
    fmi2Status status = restore(m, "fmi2DeSerializeFMUstate", serializedState, size);
    if (status != fmi2OK) return status;
    status = fmi2GetFMUstate(c, FMUstate);
    m->s = current;
    return status;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return fail((ModelInstance *)c, "fmi2GetDirectionalDerivative", "not provided");
}

/* ---------------------------------------------------------------- Co-Simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fail((ModelInstance *)c, "fmi2SetRealInputDerivatives", "not supported");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fail((ModelInstance *)c, "fmi2GetRealOutputDerivatives", "not supported");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    ModelInstance *m = (ModelInstance *)c;
    fmi2Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (m->s.mode != MODE_STEP) return fail(m, "fmi2DoStep", "not in step mode (initialize first)");
    if (!(communicationStepSize > 0.0)) return fail(m, "fmi2DoStep", "communication step size must be positive");
    if (fabs(currentCommunicationPoint - m->s.time) > 1e-9 * fmax(1.0, fabs(m->s.time))) {
        log_message(m, fmi2Error, "logStatusError",
                    "fmi2DoStep: communication point %g does not match the FMU time %g",
                    currentCommunicationPoint, m->s.time);
        return fmi2Error;
    }
    m->s.time = currentCommunicationPoint;
    status = integrate(m, communicationStepSize);
    if (status != fmi2OK) m->s.mode = MODE_ERROR;
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return fail((ModelInstance *)c, "fmi2CancelStep", "steps are synchronous");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    (void)value;
    return fail((ModelInstance *)c, "fmi2GetStatus", "steps are synchronous");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    ModelInstance *m = (ModelInstance *)c;
    if (s != fmi2LastSuccessfulTime) return fail(m, "fmi2GetRealStatus", "unsupported status kind");
    *value = m->s.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    return fail((ModelInstance *)c, "fmi2GetIntegerStatus", "unsupported status kind");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    ModelInstance *m = (ModelInstance *)c;
    if (s != fmi2Terminated) return fail(m, "fmi2GetBooleanStatus", "unsupported status kind");
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    return fail((ModelInstance *)c, "fmi2GetStringStatus", "unsupported status kind");
}

/* ---------------------------------------------------------------- Model Exchange */

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    (void)c;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo)
{
    (void)c;
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    (void)c;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)c;
    (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    ((ModelInstance *)c)->s.time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    ModelInstance *m = (ModelInstance *)c;
    size_t i;
    if (nx != MODEL_N_STATES) return fail(m, "fmi2SetContinuousStates", "wrong number of states");
    for (i = 0; i < nx; i++)
        if (!isfinite(x[i])) {
            log_message(m, fmi2Error, "logStatusError", "fmi2SetContinuousStates: %s = %g is not finite",
                        MODEL_VARIABLES[MODEL_STATE_VR[i]].name, x[i]);
            return fmi2Error;
        }
    store_state_vector(m, x);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    ModelInstance *m = (ModelInstance *)c;
    double x[MAX_STATES];
    if (nx != MODEL_N_STATES) return fail(m, "fmi2GetDerivatives", "wrong number of states");
    state_vector(m, x);
    model_derivatives(m->s.r, x, derivatives);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators;
    return ni == 0 ? fmi2OK : fail((ModelInstance *)c, "fmi2GetEventIndicators", "this model has no event indicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    ModelInstance *m = (ModelInstance *)c;
    if (nx != MODEL_N_STATES) return fail(m, "fmi2GetContinuousStates", "wrong number of states");
    state_vector(m, x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    ModelInstance *m = (ModelInstance *)c;
    size_t i;
    if (nx != MODEL_N_STATES) return fail(m, "fmi2GetNominalsOfContinuousStates", "wrong number of states");
    for (i = 0; i < nx; i++) x_nominal[i] = MODEL_VARIABLES[MODEL_STATE_VR[i]].nominal;
    return fmi2OK;
}

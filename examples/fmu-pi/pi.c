/*
 * evsil_pi: a small PI speed controller as an FMI 2.0 co-simulation FMU,
 * written against the FMI headers alone (the ones FMPy ships in
 * fmpy/c-code) -- a stand-in for a foreign VCU model on the evsil bench.
 *
 * Inputs:  VehicleSpeed (km/h, from ESC_State), MotorTorqueMaxDrive (Nm,
 *          from MCU_State), bench.target_speed_kmh (the scenario's drive
 *          cycle, which evsil-fmu-host provides).
 * Outputs: MotorTorqueReq (Nm), HydBrakeTorqueReq (Nm at the wheels),
 *          MotorMode (1 = DRIVE), VcuState (2 = DRIVE), TargetSpeed (km/h).
 * Parameters: kp (Nm per km/h), ki (Nm per km/h s), torque_max (Nm, both ways),
 *          brake_ratio (wheel Nm of brake per motor Nm of negative demand).
 *
 * The law: u = kp e + ki integral(e), e = target - speed; u > 0 is motor
 * torque, u < 0 hydraulic brake (u * brake_ratio); the integral is held
 * while u saturates (conditional integration).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define GUID "{5f6a1c2e-9b1d-4c1e-8d3a-e5c1f0a1b2c3}"

enum {
    VR_SPEED = 0, VR_TARGET = 1,
    VR_TORQUE = 2, VR_BRAKE = 3, VR_TARGET_OUT = 4,
    VR_KP = 5, VR_KI = 6, VR_TMAX = 7, VR_BRATIO = 8, VR_MAXDRIVE = 9,
    N_REAL = 10
};
enum { VR_MODE = 100, VR_STATE = 101 };

typedef struct {
    fmi2Real r[N_REAL];
    fmi2Real integral;
    fmi2Real time;
    const fmi2CallbackFunctions *cb;
    fmi2String name;
} Pi;

static void logmsg(Pi *p, fmi2Status s, const char *msg) {
    if (p->cb && p->cb->logger) p->cb->logger(p->cb->componentEnvironment, p->name, s, "logStatusError", msg);
}

static void control(Pi *p, fmi2Real dt) {
    fmi2Real e = p->r[VR_TARGET] - p->r[VR_SPEED];
    fmi2Real tmax = p->r[VR_TMAX];
    /* Never ask for more than the MCU says it can give. */
    fmi2Real dmax = p->r[VR_MAXDRIVE] < tmax ? p->r[VR_MAXDRIVE] : tmax;
    fmi2Real u = p->r[VR_KP] * e + p->r[VR_KI] * (p->integral + e * dt);
    if (u < dmax && u > -tmax) p->integral += e * dt; /* conditional integration */
    else u = u > 0 ? dmax : -tmax;
    p->r[VR_TORQUE] = u > 0 ? u : 0.0;
    p->r[VR_BRAKE] = u < 0 ? -u * p->r[VR_BRATIO] : 0.0;
    /* At standstill with a zero target, hold the vehicle. */
    if (p->r[VR_TARGET] <= 0.0 && p->r[VR_SPEED] < 0.5) {
        p->r[VR_TORQUE] = 0.0;
        p->integral = 0.0;
        p->r[VR_BRAKE] = 500.0;
    }
    p->r[VR_TARGET_OUT] = p->r[VR_TARGET];
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    (void)res; (void)visible; (void)logging;
    if (type != fmi2CoSimulation) return NULL;
#ifdef EVSIL_PI_CRASH
    /* The bad-input tests build a variant that crashes here. */
    volatile int *nowhere = NULL;
    *nowhere = 1;
#endif
    if (guid && strcmp(guid, GUID) != 0) return NULL;
    Pi *p = calloc(1, sizeof(Pi));
    if (!p) return NULL;
    p->cb = cb;
    p->name = name;
    p->r[VR_KP] = 400.0;
    p->r[VR_KI] = 1000.0;
    p->r[VR_TMAX] = 500.0;
    p->r[VR_BRATIO] = 10.0;
    return p;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)c; (void)on; (void)n; (void)cats; return fmi2OK;
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real start, fmi2Boolean sd, fmi2Real stop) {
    (void)td; (void)tol; (void)sd; (void)stop;
    ((Pi *)c)->time = start;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { control((Pi *)c, 0.0); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { Pi *p = c; p->integral = 0; p->time = 0; return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Pi *p = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_REAL) { logmsg(p, fmi2Error, "fmi2GetReal: unknown value reference"); return fmi2Error; }
        v[i] = p->r[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Pi *p = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_REAL) { logmsg(p, fmi2Error, "fmi2SetReal: unknown value reference"); return fmi2Error; }
        p->r[vr[i]] = v[i];
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Pi *p = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == VR_MODE) v[i] = 1;
        else if (vr[i] == VR_STATE) v[i] = 2;
        else { logmsg(p, fmi2Error, "fmi2GetInteger: unknown value reference"); return fmi2Error; }
    }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)vr; (void)v;
    if (n) { logmsg(c, fmi2Error, "fmi2SetInteger: no integer inputs"); return fmi2Error; }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Pi *p = c;
    (void)noSetPrior;
    if (h <= 0) { logmsg(p, fmi2Error, "fmi2DoStep: step size must be positive"); return fmi2Error; }
    p->time = t + h;
    control(p, h);
    return fmi2OK;
}

/* Not supported: state, derivatives, asynchronous steps. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)c; (void)s; (void)n; return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)c; (void)s; (void)b; (void)n; return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)c; (void)b; (void)n; (void)s; return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz; return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { (void)c; (void)k; (void)v; return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    if (k != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Pi *)c)->time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) { (void)c; (void)k; (void)v; return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) { (void)c; (void)k; (void)v; return fmi2Discard; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) { (void)c; (void)k; (void)v; return fmi2Discard; }

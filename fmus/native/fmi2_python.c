/* FMI 2.0 co-simulation functions of an FMU implemented in Python.
 *
 * This is the FMU's binary: every fmi2XXX call becomes one call of a method of the
 * Python object that `maglev_fmi.instantiate` returns, which answers with an fmi2Status
 * (the Python side checks values, the state machine and the model). The binary only
 * carries the calls across (fmi2_python.h names its parts):
 *
 * - Python is borrowed from the host when the host already runs it (fmpy, libcosimpy);
 *   otherwise (a C host) a libpython is loaded with RTLD_GLOBAL and initialized once:
 *   the one MAGLEV_LIBPYTHON names (with PYTHONHOME and PYTHONPATH as the environment
 *   sets them: what `maglev fmu-env` prints), else the build's hint in
 *   resources/python.txt (libpython, home and site-packages of the interpreter that
 *   built the FMU). When neither loads, the log names each place tried and the
 *   variables to set, and fmi2Instantiate returns NULL.
 * - The binary resolves every Python C-API function it uses at run time (dlsym), so it
 *   loads in any host: no undefined Python symbols at load time.
 * - Every Python call holds the GIL (PyGILState_Ensure/Release) and owns its references
 *   exactly once; no Python object outlives the call that made it except the instance.
 * - Python is never finalized by this library: a process exit tears nothing down that
 *   threads (BLAS pools, the host's own) may still use. See fmus/README.md.
 * - In stepping mode, gets and sets of inputs and outputs are answered from value tables
 *   the Python instance shares (maglev_fmi.Shared) without a Python call; anything they
 *   do not cover, or a value out of range, goes to Python as every other call does.
 *   A doStep may be taken by the model's compiled step on those tables (`NativeStep`);
 *   a step it does not take goes to Python.
 * - FMU states are plain bytes copied into memory this library owns; the Python side
 *   validates them completely before they touch an instance.
 *
 * Memory is allocated with malloc/free: nothing allocated here is handed to the host
 * for it to free, and the host's callbacks (Python functions under fmpy) would need
 * the GIL at times the standard does not define.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_python.h"

/* The contract with the Python side, which checks it at every instantiation and refuses
 * the instance on a mismatch (fmi_shared.contract_problem): the layout of `Shared` and
 * `SharedTable` as this compiler laid them out, the constants of fmi2_python.h, and the
 * methods of maglev_fmi.Instance the binary calls, with their numbers of arguments (every name and
 * format below; tests/fmus/test_contract.py checks this list against them). */
#define FIELD(type, field) {#type "." #field, offsetof(type, field), sizeof(((type*)0)->field)}
static const struct { const char* name; size_t offset, size; } CONTRACT_FIELDS[] = {
    {"Shared", 0, sizeof(Shared)}, FIELD(Shared, fast), FIELD(Shared, dirty),
    FIELD(Shared, stale), FIELD(Shared, reserved), FIELD(Shared, step), FIELD(Shared, context),
    FIELD(Shared, real), FIELD(Shared, integer), FIELD(Shared, boolean),
    {"SharedTable", 0, sizeof(SharedTable)}, FIELD(SharedTable, n), FIELD(SharedTable, value),
    FIELD(SharedTable, low), FIELD(SharedTable, high), FIELD(SharedTable, access),
};
#define PYTHON_METHODS                                                                       \
    "alive/0 shared_address/0 free/0 set_debug_logging/1 setup_experiment/5 "             \
    "enter_initialization_mode/0 exit_initialization_mode/0 terminate/0 reset/0 "         \
    "get_real/3 get_integer/3 get_boolean/3 get_string/3 set_real/3 set_integer/3 "       \
    "set_boolean/3 set_string/3 get_state/0 set_state/2 check_state/2 do_step/2 "         \
    "last_successful_time/0"

/* "name=offset:size ..." of CONTRACT_FIELDS, the constants as "name=value", then
 * "methods=" and PYTHON_METHODS with commas */
static void describe_contract(char* out, size_t size) {
    size_t used = 0;
    for (size_t i = 0; i < sizeof CONTRACT_FIELDS / sizeof CONTRACT_FIELDS[0]; i++)
        used += (size_t)snprintf(out + used, used < size ? size - used : 0, "%s=%zu:%zu ",
                                 CONTRACT_FIELDS[i].name, CONTRACT_FIELDS[i].offset,
                                 CONTRACT_FIELDS[i].size);
    used += (size_t)snprintf(out + used, used < size ? size - used : 0,
                             "NATIVE_TAKEN=%d SERVE_GET=%u SERVE_SET=%u methods=",
                             NATIVE_TAKEN, SERVE_GET, SERVE_SET);
    for (const char* m = PYTHON_METHODS; *m != '\0' && used + 1 < size; m++)
        out[used++] = *m == ' ' ? ',' : *m;
    if (used < size) out[used] = '\0'; else out[size - 1] = '\0';
}

/* ---- logging ---- */
void log_message(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment,
                 const char* name, fmi2Status status, const char* category,
                 const char* message) {
    if (logger != NULL)
        logger(environment, name, status, category, "%s", message);
}

/* called from Python through ctypes: (instance, status, category, message) */
static void python_log(void* instance, int status, const char* category, const char* message) {
    Instance* self = (Instance*)instance;
    if (self != NULL)
        log_message(self->logger, self->environment, self->name, (fmi2Status)status,
                    category, message);
}

/* ---- calling the Python instance ---- */
fmi2Status finish(Instance* self, PyObject* result, const char* function) {
    long status = fmi2Error;
    if (result == NULL) {
        py.ErrClear();
        log_message(self->logger, self->environment, self->name, fmi2Error, "logStatusError",
                    function);
    } else {
        status = py.LongAsLong(result);
        py.DecRef(result);
        if (status < fmi2OK || status > fmi2Fatal) {
            py.ErrClear();
            status = fmi2Error;
        }
    }
    return (fmi2Status)status;
}

int bad_arrays(Instance* self, const void* vr, size_t nvr, const void* value,
               const char* function) {
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        char message[256];
        snprintf(message, sizeof message, "%s: NULL array for %zu values", function, nvr);
        log_message(self->logger, self->environment, self->name, fmi2Error, "logStatusError",
                    message);
        return 1;
    }
    return 0;
}

int not_supported(Instance* self, const char* function) {
    char message[256];
    snprintf(message, sizeof message, "%s is not supported by this FMU (see its "
             "modelDescription capability flags)", function);
    log_message(self->logger, self->environment, self->name, fmi2Error, "logStatusError",
                message);
    return fmi2Error;
}

/* ---- inquiry ---- */
EXPORT const char* fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char* fmi2GetVersion(void) { return "2.0"; }

/* ---- life cycle ---- */
static void decode_uri(const char* uri, char* out, size_t size) {
    const char* p = uri;
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (strncmp(p, "localhost/", 10) == 0) p += 9;
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    }
    size_t n = 0;
    while (*p != '\0' && n + 1 < size) {
        unsigned int byte;
        if (p[0] == '%' && p[1] != '\0' && p[2] != '\0' && sscanf(p + 1, "%2x", &byte) == 1) {
            out[n++] = (char)byte;
            p += 3;
        } else {
            out[n++] = *p++;
        }
    }
    out[n] = '\0';
    while (n > 1 && out[n - 1] == '/') out[--n] = '\0';
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions* functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn) {
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment environment = functions ? functions->componentEnvironment : NULL;
    const char* name = instanceName ? instanceName : "";
    char resources[4096];
    if (fmuType != fmi2CoSimulation || fmuGUID == NULL || fmuResourceLocation == NULL) {
        log_message(logger, environment, name, fmi2Error, "logStatusError",
                    "fmi2Instantiate: this FMU is co-simulation only and needs its GUID and "
                    "resource location");
        return NULL;
    }
    decode_uri(fmuResourceLocation, resources, sizeof resources);
    const char* python_problem = python_start(resources);
    if (python_problem[0] != '\0') {
        log_message(logger, environment, name, fmi2Error, "logStatusError", python_problem);
        return NULL;
    }
    Instance* self = calloc(1, sizeof(Instance));
    if (self == NULL) return NULL;
    self->logger = logger;
    self->environment = environment;
    self->name = strdup(name);
    int gil = py.GILStateEnsure();
    /* maglev_boot.py runs by path: it loads the FMU's own code (see its docstring) */
    char boot_path[sizeof resources + 32];
    snprintf(boot_path, sizeof boot_path, "%s/maglev_boot.py", resources);
    PyObject* runpy = py.ImportModule("runpy");
    PyObject* boot = runpy ? py.CallMethod(runpy, "run_path", "(s)", boot_path) : NULL;
    PyObject* function = boot ? py.CallMethod(boot, "get", "(s)", "instantiate") : NULL;
    PyObject* module = function;  /* non-NULL: the FMU's Python code could be started */
    char contract[2048];
    describe_contract(contract, sizeof contract);
    if (function != NULL)
        self->object = py.CallMethod(function, "__call__", "(sssKKiis)", resources, name,
                                     fmuGUID, (unsigned long long)(uintptr_t)&python_log,
                                     (unsigned long long)(uintptr_t)self, (int)visible,
                                     (int)loggingOn, contract);
    if (self->object == NULL && function != NULL)  /* it raised: a bug, said here */
        log_message(logger, environment, name, fmi2Error, "logStatusError",
                    "fmi2Instantiate: internal error in the FMU's resources/maglev_boot.py");
    if (self->object == NULL) py.ErrClear();
    PyObject* objects[] = {function, boot, runpy};
    for (size_t i = 0; i < sizeof objects / sizeof objects[0]; i++)
        if (objects[i]) py.DecRef(objects[i]);
    if (self->object != NULL) {  /* None (no method `alive`): failed, the reason is logged */
        PyObject* answer = py.CallMethod(self->object, "alive", NULL);
        long alive = answer ? py.LongAsLong(answer) : 0;
        if (answer) py.DecRef(answer);
        if (!alive) {
            py.ErrClear();
            py.DecRef(self->object);
            self->object = NULL;
        }
    }
    if (self->object != NULL) {  /* 0 or an error: no values are served here */
        PyObject* address = py.CallMethod(self->object, "shared_address", NULL);
        self->shared = address ? (Shared*)(uintptr_t)py.LongAsUnsignedLongLong(address) : NULL;
        if (address) py.DecRef(address);
        if (py.ErrOccurred()) {
            py.ErrClear();
            self->shared = NULL;
        }
    }
    py.GILStateRelease(gil);
    if (self->object == NULL) {
        if (module == NULL)
            log_message(logger, environment, name, fmi2Error, "logStatusError",
                        "fmi2Instantiate: cannot run the FMU's resources/maglev_boot.py "
                        "(is the FMU unpacked completely, and is its Python complete?)");
        free(self->name);
        free(self);
        return NULL;
    }
    return self;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    Instance* self = (Instance*)c;
    if (self == NULL) return;
    self->shared = NULL;  /* the Python instance owns it */
    int gil = py.GILStateEnsure();
    PyObject* result = py.CallMethod(self->object, "free", NULL);
    if (result) py.DecRef(result); else py.ErrClear();
    py.DecRef(self->object);
    py.GILStateRelease(gil);
    free(self->name);
    free(self);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[]) {
    INSTANCE(c);
    (void)nCategories; (void)categories;
    CALL(self, "set_debug_logging", "(i)", (int)loggingOn);
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    INSTANCE(c);
    CALL(self, "setup_experiment", "(iddid)", (int)toleranceDefined, tolerance, startTime,
         (int)stopTimeDefined, stopTime);
}

/* the calls without arguments: one method each */
#define NO_ARGUMENTS(function, method)                                                    \
    EXPORT fmi2Status function(fmi2Component c) {                                          \
        INSTANCE(c);                                                                       \
        CALL(self, method, "()", NULL);                                                    \
    }
NO_ARGUMENTS(fmi2EnterInitializationMode, "enter_initialization_mode")
NO_ARGUMENTS(fmi2ExitInitializationMode, "exit_initialization_mode")
NO_ARGUMENTS(fmi2Terminate, "terminate")
NO_ARGUMENTS(fmi2Reset, "reset")

/* ---- derivatives: not provided (capability flags say so) ---- */
EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                               size_t nu, const fmi2ValueReference z[],
                                               size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    INSTANCE(c);
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return not_supported(self, "fmi2GetDirectionalDerivative");
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t nvr, const fmi2Integer order[],
                                              const fmi2Real value[]) {
    INSTANCE(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_supported(self, "fmi2SetRealInputDerivatives");
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t nvr, const fmi2Integer order[],
                                               fmi2Real value[]) {
    INSTANCE(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_supported(self, "fmi2GetRealOutputDerivatives");
}

/* ---- stepping ---- */
EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    Shared* shared = self->shared;
    if (shared != NULL && shared->fast && shared->step != NULL
            && shared->step(shared->context, currentCommunicationPoint,
                            communicationStepSize) == NATIVE_TAKEN) {
        if (shared->stale < INT32_MAX) shared->stale += 1;  /* a count, saturated */
        return fmi2OK;
    }
    CALL(self, "do_step", "(dd)", currentCommunicationPoint, communicationStepSize);
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    INSTANCE(c);
    return not_supported(self, "fmi2CancelStep (doStep never returns fmi2Pending)");
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status* value) {
    INSTANCE(c);
    (void)s; (void)value;
    return not_supported(self, "fmi2GetStatus (doStep never returns fmi2Pending)");
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real* value) {
    INSTANCE(c);
    if (s != fmi2LastSuccessfulTime || value == NULL)
        return not_supported(self, "fmi2GetRealStatus other than fmi2LastSuccessfulTime");
    int gil = py.GILStateEnsure();
    PyObject* result = py.CallMethod(self->object, "last_successful_time", NULL);
    fmi2Status status = fmi2Error;
    if (result != NULL) {
        *value = py.FloatAsDouble(result);
        py.DecRef(result);
        status = fmi2OK;
    }
    py.ErrClear();
    py.GILStateRelease(gil);
    return status;
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Integer* value) {
    INSTANCE(c);
    (void)s; (void)value;
    return not_supported(self, "fmi2GetIntegerStatus");
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Boolean* value) {
    INSTANCE(c);
    if (s != fmi2Terminated || value == NULL)
        return not_supported(self, "fmi2GetBooleanStatus other than fmi2Terminated");
    *value = 0;  /* the FMU never asks to end the simulation */
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                                      fmi2String* value) {
    INSTANCE(c);
    (void)s; (void)value;
    return not_supported(self, "fmi2GetStringStatus");
}

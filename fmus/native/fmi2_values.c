/* The FMU binary's values and FMU states (fmi2_python.h has what it shares). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_python.h"

/* ---- values ----
 * In stepping mode a get or set of Reals, Integers or Booleans that the shared tables
 * serve (outputs and inputs; a set only of inputs, with every value in its declared
 * range) is answered here. Anything else (a parameter, an unknown value reference, a
 * value out of range, another mode) goes to the Python side, which reads and writes the
 * host's arrays by address and answers with the error and its message. */
#define TABLE(kind) (self->shared ? &self->shared->kind : NULL)

static const SharedTable* served(const Instance* self, const SharedTable* table,
                                 const fmi2ValueReference* vr, size_t nvr, unsigned mode) {
    if (table == NULL || !self->shared->fast || table->access == NULL) return NULL;
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= table->n || !(table->access[vr[i]] & mode)) return NULL;
    return table;
}

/* a served get: the values by value reference, `size` bytes each (double or int32_t) */
static int get_here(Instance* self, const SharedTable* table, const fmi2ValueReference* vr,
                    size_t nvr, void* value, size_t size) {
    const SharedTable* t = served(self, table, vr, nvr, SERVE_GET);
    if (t == NULL) return 0;
    const char* source = t->value;
    for (size_t i = 0; i < nvr; i++)
        memcpy((char*)value + i * size, source + (size_t)vr[i] * size, size);
    return 1;
}

static int set_real_here(Instance* self, const SharedTable* table, const fmi2ValueReference* vr,
                         size_t nvr, const fmi2Real* value) {
    const SharedTable* t = served(self, table, vr, nvr, SERVE_SET);
    if (t == NULL) return 0;
    const double *low = t->low, *high = t->high;
    for (size_t i = 0; i < nvr; i++)
        if (!(low[vr[i]] <= value[i] && value[i] <= high[vr[i]])) return 0;  /* also NaN */
    double* v = t->value;
    for (size_t i = 0; i < nvr; i++) v[vr[i]] = value[i];
    self->shared->dirty = 1;
    return 1;
}

static int set_int_here(Instance* self, const SharedTable* table, const fmi2ValueReference* vr,
                        size_t nvr, const int* value) {
    const SharedTable* t = served(self, table, vr, nvr, SERVE_SET);
    if (t == NULL) return 0;
    const int32_t *low = t->low, *high = t->high;
    if (low != NULL)
        for (size_t i = 0; i < nvr; i++)
            if (!(low[vr[i]] <= value[i] && value[i] <= high[vr[i]])) return 0;
    int32_t* v = t->value;
    for (size_t i = 0; i < nvr; i++) v[vr[i]] = low != NULL ? value[i] : value[i] != 0;
    self->shared->dirty = 1;
    return 1;
}

#define ACCESS(function, method, here)                                                    \
    INSTANCE(c);                                                                          \
    if (bad_arrays(self, vr, nvr, value, function)) return fmi2Error;                      \
    if (nvr == 0 || (here)) return fmi2OK;                                                \
    CALL(self, method, "(KnK)", ADDRESS(vr), (Py_ssize_t)nvr, ADDRESS(value))

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              fmi2Real value[]) {
    ACCESS("fmi2GetReal", "get_real",
           get_here(self, TABLE(real), vr, nvr, value, sizeof(double)));
}
EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Integer value[]) {
    ACCESS("fmi2GetInteger", "get_integer",
           get_here(self, TABLE(integer), vr, nvr, value, sizeof(int32_t)));
}
EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Boolean value[]) {
    ACCESS("fmi2GetBoolean", "get_boolean",
           get_here(self, TABLE(boolean), vr, nvr, value, sizeof(int32_t)));
}
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                fmi2String value[]) {
    ACCESS("fmi2GetString", "get_string", 0);
}
EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              const fmi2Real value[]) {
    ACCESS("fmi2SetReal", "set_real", set_real_here(self, TABLE(real), vr, nvr, value));
}
EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Integer value[]) {
    ACCESS("fmi2SetInteger", "set_integer", set_int_here(self, TABLE(integer), vr, nvr, value));
}
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Boolean value[]) {
    ACCESS("fmi2SetBoolean", "set_boolean", set_int_here(self, TABLE(boolean), vr, nvr, value));
}
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                const fmi2String value[]) {
    ACCESS("fmi2SetString", "set_string", 0);
}

/* ---- FMU state: bytes owned here, validated by the Python side ---- */
static State* make_state(const char* data, size_t size) {
    State* state = malloc(sizeof(State) + size);
    if (state == NULL) return NULL;
    state->magic = STATE_MAGIC;
    state->size = size;
    memcpy(state->data, data, size);
    return state;
}

static State* own_state(Instance* self, fmi2FMUstate s, const char* function) {
    State* state = (State*)s;
    if (state == NULL || state->magic != STATE_MAGIC) {
        char message[256];
        snprintf(message, sizeof message, "%s: not an FMU state of this FMU", function);
        log_message(self->logger, self->environment, self->name, fmi2Error, "logStatusError",
                    message);
        return NULL;
    }
    return state;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* FMUstate) {
    INSTANCE(c);
    if (FMUstate == NULL) return fmi2Error;
    int gil = py.GILStateEnsure();
    PyObject* bytes = py.CallMethod(self->object, "get_state", NULL);
    char* data = NULL;
    Py_ssize_t size = 0;
    fmi2Status status = fmi2Error;
    if (bytes != NULL && py.BytesAsStringAndSize(bytes, &data, &size) == 0) {
        State* state = make_state(data, (size_t)size);
        if (state != NULL) {
            if (*FMUstate != NULL && ((State*)*FMUstate)->magic == STATE_MAGIC)
                free(*FMUstate);  /* the standard: overwrite a state given back to us */
            *FMUstate = state;
            status = fmi2OK;
        }
    }
    if (bytes) py.DecRef(bytes);
    if (status != fmi2OK) {
        py.ErrClear();
        log_message(self->logger, self->environment, self->name, fmi2Error, "logStatusError",
                    "fmi2GetFMUstate: the instance has no state to take (see the log above)");
    }
    py.GILStateRelease(gil);
    return status;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    INSTANCE(c);
    State* state = own_state(self, FMUstate, "fmi2SetFMUstate");
    if (state == NULL) return fmi2Error;
    CALL(self, "set_state", "(Kn)", ADDRESS(state->data), (Py_ssize_t)state->size);
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* FMUstate) {
    INSTANCE(c);
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    State* state = own_state(self, *FMUstate, "fmi2FreeFMUstate");
    if (state == NULL) return fmi2Error;
    state->magic = 0;
    free(state);
    *FMUstate = NULL;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                             size_t* size) {
    INSTANCE(c);
    State* state = own_state(self, FMUstate, "fmi2SerializedFMUstateSize");
    if (state == NULL || size == NULL) return fmi2Error;
    *size = state->size;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                        fmi2Byte serializedState[], size_t size) {
    INSTANCE(c);
    State* state = own_state(self, FMUstate, "fmi2SerializeFMUstate");
    if (state == NULL || serializedState == NULL || size < state->size) return fmi2Error;
    memcpy(serializedState, state->data, state->size);
    return fmi2OK;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                          size_t size, fmi2FMUstate* FMUstate) {
    INSTANCE(c);
    if (FMUstate == NULL || (serializedState == NULL && size > 0)) return fmi2Error;
    int gil = py.GILStateEnsure();
    PyObject* result = py.CallMethod(self->object, "check_state", "(Kn)",
                                     ADDRESS(serializedState), (Py_ssize_t)size);
    fmi2Status status = finish(self, result, "internal error in check_state");
    py.GILStateRelease(gil);
    if (status > fmi2Warning) return status;
    State* state = make_state(serializedState, size);
    if (state == NULL) return fmi2Error;
    *FMUstate = state;
    return fmi2OK;
}

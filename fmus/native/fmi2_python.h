/* What the parts of the FMU's binary share: the FMI 2.0 types, the Python C-API
 * functions resolved at run time, the memory shared with the Python side and the helpers
 * every FMI function uses. The parts: fmi2_python.c (what the binary does, the life
 * cycle, stepping and the contract with the Python side), fmi2_values.c (values and FMU
 * states) and python_host.c (finding and starting Python). Only the fmi2 functions are
 * exported (EXPORT; the build hides every other symbol). */
#ifndef FMI2_PYTHON_H
#define FMI2_PYTHON_H
#include <stddef.h>
#include <stdint.h>

/* ---- FMI 2.0 types (fmi2TypesPlatform.h, fmi2FunctionTypes.h) ---- */
typedef void* fmi2Component;
typedef void* fmi2ComponentEnvironment;
typedef void* fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char* fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime,
               fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status,
                                   fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void* (*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void*);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define EXPORT __attribute__((visibility("default")))

/* ---- the Python C-API functions used, resolved at run time ---- */
typedef struct _object PyObject;
typedef ptrdiff_t Py_ssize_t;
typedef struct {
    int (*IsInitialized)(void);
    void (*InitializeEx)(int);
    void* (*EvalSaveThread)(void);
    int (*GILStateEnsure)(void);
    void (*GILStateRelease)(int);
    PyObject* (*ImportModule)(const char*);
    PyObject* (*GetAttrString)(PyObject*, const char*);
    PyObject* (*CallMethod)(PyObject*, const char*, const char*, ...);
    long (*LongAsLong)(PyObject*);
    unsigned long long (*LongAsUnsignedLongLong)(PyObject*);
    double (*FloatAsDouble)(PyObject*);
    int (*BytesAsStringAndSize)(PyObject*, char**, Py_ssize_t*);
    void (*DecRef)(PyObject*);
    PyObject* (*ErrOccurred)(void);
    void (*ErrClear)(void);
} PythonApi;
extern PythonApi py;  /* python_host.c */


/* The values a get or set may be served from here, without Python (maglev_fmi.Shared,
 * whose ctypes layout this mirrors). The Python instance owns the memory and keeps it
 * current; `fast` is 1 only while it is (in stepping mode, between its calls). */
typedef struct {
    uint32_t n;              /* value references 0 .. n-1 */
    void* value;             /* double[n] (Real) or int32_t[n] (Integer, Boolean) */
    const void* low;         /* a set is served only if low <= value <= high (not NaN); */
    const void* high;        /* NULL for Booleans (no range) */
    const uint8_t* access;   /* per value reference: SERVE_GET | SERVE_SET */
} SharedTable;
/* A doStep taken here without Python: the model's compiled step (a numba cfunc) on
 * memory the Python instance owns, which reads the inputs from and writes the outputs
 * into the tables. It returns NATIVE_TAKEN when it took the step, anything else (0 when
 * it raised) to hand the call to Python, which then repeats every check and answers. */
typedef int32_t (*NativeStep)(int64_t* context, double t, double h);
typedef struct {
    int32_t fast;
    int32_t dirty;           /* set here after a set served here: Python reads the values */
    int32_t stale;           /* native steps since Python took over their results */
    int32_t reserved;
    NativeStep step;         /* or NULL */
    int64_t* context;
    SharedTable real, integer, boolean;
} Shared;
#define NATIVE_TAKEN 1  /* native_memory.TAKEN */
#define SERVE_GET 1u
#define SERVE_SET 2u

typedef struct {
    PyObject* object;  /* the Python instance (maglev_fmi.Instance) */
    Shared* shared;    /* or NULL: every call goes to Python */
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment environment;
    char* name;
} Instance;

typedef struct {
    uint32_t magic;
    size_t size;
    fmi2Byte data[];
} State;
#define STATE_MAGIC 0x4d475354u  /* "MGST" */

/* ---- python_host.c ---- */
/* Python started once per process (borrowed from the host, or loaded for a host without
 * one, the build's hint read from `resources`/python.txt of the first instance): "" when
 * it is usable, else why not and what to set. */
const char* python_start(const char* resources);

/* ---- fmi2_python.c: calling the Python instance ---- */
void log_message(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment,
                 const char* name, fmi2Status status, const char* category,
                 const char* message);
/* the status a Python call returned (fmi2Error, logged as `function`, if it raised) */
fmi2Status finish(Instance* self, PyObject* result, const char* function);
/* 1, logged, when arrays for nvr > 0 values are NULL */
int bad_arrays(Instance* self, const void* vr, size_t nvr, const void* value,
               const char* function);
/* fmi2Error, logged with what is not supported */
int not_supported(Instance* self, const char* function);

#define CALL(self, function, format, ...)                                                   \
    do {                                                                                   \
        int gil_ = py.GILStateEnsure();                                                    \
        PyObject* result_ = py.CallMethod((self)->object, function, format, __VA_ARGS__); \
        fmi2Status status_ = finish((self), result_, "internal error in " function);       \
        py.GILStateRelease(gil_);                                                          \
        return status_;                                                                    \
    } while (0)

#define INSTANCE(c) Instance* self = (Instance*)(c); if (self == NULL) return fmi2Error

#define ADDRESS(p) ((unsigned long long)(uintptr_t)(p))

#endif

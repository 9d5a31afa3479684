/* FMI 2.0 co-simulation functions of an FMU implemented in Python.
 *
 * This is the FMU's binary: every fmi2XXX call becomes one call of a method of the
 * Python object that `maglev_fmi.instantiate` returns, which answers with an fmi2Status
 * (the Python side checks values, the state machine and the model). This file only
 * carries the calls across:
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
#define _GNU_SOURCE  /* dladdr */
#include <dlfcn.h>
#include <pthread.h>
#include <unistd.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* glibc 2.34 moved the dl functions and pthread_once from libdl and libpthread
 * into libc under new symbol versions, and a binary linked against those does not load
 * on an older glibc. Every glibc still defines the old versions, so the binary asks for
 * those; with libdl.so.2 and libpthread.so.0 among its NEEDED libraries (the build links
 * them with --no-as-needed) a glibc as old as 2.17 (manylinux2014) finds them there.
 * tests/fmus/test_portable.py reads the versions the binary needs. */
#if defined(__x86_64__) && defined(__GLIBC__)
__asm__(".symver dladdr,dladdr@GLIBC_2.2.5");
__asm__(".symver dlclose,dlclose@GLIBC_2.2.5");
__asm__(".symver dlopen,dlopen@GLIBC_2.2.5");
__asm__(".symver dlsym,dlsym@GLIBC_2.2.5");
__asm__(".symver dlerror,dlerror@GLIBC_2.2.5");
__asm__(".symver pthread_once,pthread_once@GLIBC_2.2.5");
#endif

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
static struct {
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
} py;

static pthread_once_t python_once = PTHREAD_ONCE_INIT;
static char python_problem[8192] = "";  /* why Python is unusable, or "" */
static int python_initialized_here = 0;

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

/* The contract with the Python side, which checks it at every instantiation and refuses
 * the instance on a mismatch (fmi_shared.contract_problem): the layout of `Shared` and
 * `SharedTable` as this compiler laid them out, the constants above, and the methods of
 * maglev_fmi.Instance this file calls, with their numbers of arguments (every name and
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

/* ---- logging ---- */
static void log_message(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment,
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

/* ---- starting Python ---- */
static void* resolve(void* library, const char* symbol) {
    void* f = dlsym(library, symbol);
    if (f == NULL && python_problem[0] == '\0')
        snprintf(python_problem, sizeof python_problem,
                 "the Python C-API function %s is not available", symbol);
    return f;
}

static char* read_line(FILE* file, char* buffer, size_t size) {
    if (fgets(buffer, (int)size, file) == NULL)
        return NULL;
    buffer[strcspn(buffer, "\r\n")] = '\0';
    return buffer;
}

static char resources_of_first[4096] = "";  /* resources folder whose python.txt is used */

/* Append to python_problem (what was tried and why it failed). */
static void tried(const char* format, ...) {
    size_t used = strlen(python_problem);
    va_list arguments;
    va_start(arguments, format);
    if (used + 1 < sizeof python_problem)
        vsnprintf(python_problem + used, sizeof python_problem - used, format, arguments);
    va_end(arguments);
}

/* Is `home` the home of the Python that `library` holds: does it have that version's
 * standard library? Py_InitializeEx aborts the process without one. */
static int home_fits(void* library, const char* home) {
    const char* (*version)(void) = (const char* (*)(void))dlsym(library, "Py_GetVersion");
    int major = 0, minor = 0;
    char os_py[4200];
    if (version == NULL || sscanf(version(), "%d.%d", &major, &minor) != 2)
        return 0;
    snprintf(os_py, sizeof os_py, "%s/lib/python%d.%d/os.py", home, major, minor);
    return access(os_py, R_OK) == 0;
}

/* `home` set to the prefix of the Python in `library`, found beside the library
 * (<prefix>/lib/libpython3.x.so, or <prefix>/lib/<multiarch>/libpython3.x.so), if that
 * prefix has its standard library. */
static int home_beside(void* library, char* home, size_t size) {
    Dl_info info;
    void* symbol = dlsym(library, "Py_GetVersion");
    char path[4096];
    if (symbol == NULL || dladdr(symbol, &info) == 0 || info.dli_fname == NULL)
        return 0;
    snprintf(path, sizeof path, "%s", info.dli_fname);
    for (int up = 0; up < 3; up++) {
        char* slash = strrchr(path, '/');
        if (slash == NULL || slash == path)
            return 0;
        *slash = '\0';
        if (up > 0 && home_fits(library, path)) {
            snprintf(home, size, "%s", path);
            return 1;
        }
    }
    return 0;
}

/* The libpython at `path`, made global, if it has a home (`home`, or where none is
 * given one beside it: then PYTHONHOME is set to that); else NULL, and why in
 * python_problem (`label` names where the path came from). It is tried with
 * RTLD_LOCAL and closed unless taken: a rejected libpython must not provide Python's
 * symbols to the extension modules of the one taken. */
static void* take_python(const char* path, const char* home, const char* label) {
    char beside[4096];
    void* library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        tried("%s%s: %s; ", label, path, dlerror());
        return NULL;
    }
    if (home != NULL ? !home_fits(library, home) : !home_beside(library, beside, sizeof beside)) {
        tried("%s%s: no standard library of its Python in %s; ", label, path,
              home != NULL ? home : "the prefix beside it (set PYTHONHOME)");
        dlclose(library);
        return NULL;
    }
    void* global = dlopen(path, RTLD_NOW | RTLD_NOLOAD | RTLD_GLOBAL);
    dlclose(library);
    if (global == NULL) {
        tried("%s%s: %s; ", label, path, dlerror());
        return NULL;
    }
    setenv("PYTHONHOME", home != NULL ? home : beside, 0);  /* the user's PYTHONHOME wins */
    return global;
}

/* A libpython loaded for a host without Python, or NULL with python_problem saying
 * where it looked; `config` is then positioned after the hint's home line when the
 * hint's libpython is the one loaded (its site-packages follow), else NULL. */
static void* load_python(FILE** config) {
    char hint[4096], home[4096], path[4200];
    const char* chosen = getenv("MAGLEV_LIBPYTHON");
    const char* user_home = getenv("PYTHONHOME");
    snprintf(python_problem, sizeof python_problem,
             "fmi2Instantiate: the host runs no Python, and none could be loaded. Set "
             "MAGLEV_LIBPYTHON (a libpython3.x.so of Python 3.10 to 3.13), PYTHONHOME (its "
             "prefix) and PYTHONPATH (site-packages holding the FMU's "
             "resources/requirements.txt); `maglev fmu-env` prints them for the Python it "
             "runs in. Tried: ");
    if (chosen != NULL && chosen[0] != '\0') {
        void* library = take_python(chosen, user_home, "MAGLEV_LIBPYTHON=");
        if (library != NULL)
            return library;
    } else {
        tried("MAGLEV_LIBPYTHON: not set; ");
    }
    snprintf(path, sizeof path, "%s/python.txt", resources_of_first);
    *config = fopen(path, "r");
    if (*config == NULL || read_line(*config, hint, sizeof hint) == NULL
            || read_line(*config, home, sizeof home) == NULL) {
        tried("the build's hint %s: missing or incomplete; ", path);
    } else {
        void* library = take_python(hint, user_home != NULL ? user_home : home,
                                    "the build's libpython (resources/python.txt) ");
        if (library != NULL)
            return library;
    }
    if (*config != NULL) {
        fclose(*config);
        *config = NULL;
    }
    return NULL;
}

static void start_python(void) {
    void* library = RTLD_DEFAULT;
    FILE* config = NULL;
    char path[4096];
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") == NULL) {  /* a host without Python */
        library = load_python(&config);
        if (library == NULL)
            return;
        python_problem[0] = '\0';
    }
    py.IsInitialized = resolve(library, "Py_IsInitialized");
    py.InitializeEx = resolve(library, "Py_InitializeEx");
    py.EvalSaveThread = resolve(library, "PyEval_SaveThread");
    py.GILStateEnsure = resolve(library, "PyGILState_Ensure");
    py.GILStateRelease = resolve(library, "PyGILState_Release");
    py.ImportModule = resolve(library, "PyImport_ImportModule");
    py.GetAttrString = resolve(library, "PyObject_GetAttrString");
    py.CallMethod = resolve(library, "PyObject_CallMethod");
    py.LongAsLong = resolve(library, "PyLong_AsLong");
    py.LongAsUnsignedLongLong = resolve(library, "PyLong_AsUnsignedLongLong");
    py.FloatAsDouble = resolve(library, "PyFloat_AsDouble");
    py.BytesAsStringAndSize = resolve(library, "PyBytes_AsStringAndSize");
    py.DecRef = resolve(library, "Py_DecRef");
    py.ErrOccurred = resolve(library, "PyErr_Occurred");
    py.ErrClear = resolve(library, "PyErr_Clear");
    if (python_problem[0] != '\0') {
        if (config) fclose(config);
        return;
    }
    if (!py.IsInitialized()) {
        py.InitializeEx(0);  /* no signal handlers: the host owns them */
        python_initialized_here = 1;
        PyObject* site = py.ImportModule("site");
        /* the hint's site-packages, where its libpython is the one loaded */
        while (site != NULL && config != NULL && read_line(config, path, sizeof path) != NULL) {
            if (path[0] == '\0') continue;
            PyObject* done = py.CallMethod(site, "addsitedir", "(s)", path);
            if (done) py.DecRef(done);
        }
        if (site) py.DecRef(site);
        if (py.ErrOccurred()) py.ErrClear();
        py.EvalSaveThread();  /* release the GIL: every call below takes it */
    }
    if (config) fclose(config);
}

/* ---- calling the Python instance ---- */
static fmi2Status finish(Instance* self, PyObject* result, const char* function) {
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

#define CALL(self, function, format, ...)                                                   \
    do {                                                                                   \
        int gil_ = py.GILStateEnsure();                                                    \
        PyObject* result_ = py.CallMethod((self)->object, function, format, __VA_ARGS__); \
        fmi2Status status_ = finish((self), result_, "internal error in " function);       \
        py.GILStateRelease(gil_);                                                          \
        return status_;                                                                    \
    } while (0)

#define INSTANCE(c) Instance* self = (Instance*)(c); if (self == NULL) return fmi2Error

static int bad_arrays(Instance* self, const void* vr, size_t nvr, const void* value,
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

static int not_supported(Instance* self, const char* function) {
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
    if (resources_of_first[0] == '\0')
        snprintf(resources_of_first, sizeof resources_of_first, "%s", resources);
    pthread_once(&python_once, start_python);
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

#define ADDRESS(p) ((unsigned long long)(uintptr_t)(p))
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

/* Python for the FMU's binary: borrowed from the host when the host already runs it
 * (fmpy, libcosimpy); otherwise (a C host) a libpython loaded with RTLD_GLOBAL and
 * initialized once (see fmi2_python.c), each place tried written down for the log. */
#define _GNU_SOURCE  /* dladdr */
#include <dlfcn.h>
#include <pthread.h>
#include <unistd.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_python.h"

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


PythonApi py;
static pthread_once_t python_once = PTHREAD_ONCE_INIT;
static char python_problem[8192] = "";  /* why Python is unusable, or "" */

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

const char* python_start(const char* resources) {
    if (resources_of_first[0] == '\0')
        snprintf(resources_of_first, sizeof resources_of_first, "%s", resources);
    pthread_once(&python_once, start_python);
    return python_problem;
}

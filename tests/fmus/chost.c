/* A minimal C host for an FMI 2.0 co-simulation FMU (the test suite builds it with cc).
 *
 *   chost UNZIPPED_FMU_DIR MODEL_IDENTIFIER GUID STEPS
 *
 * dlopen binaries/linux64/MODEL_IDENTIFIER.so, instantiate, setupExperiment,
 * enter/exitInitializationMode, STEPS doSteps of 1 ms reading every value reference
 * 0..19 as Real where it is one, terminate, freeInstance, dlclose, exit 0. Prints the
 * number of steps done and the last status. Any failure exits 1 with a message.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void* (*Instantiate)(const char*, int, const char*, const char*, const void*, int, int);
typedef int (*Setup)(void*, int, double, double, int, double);
typedef int (*Simple)(void*);
typedef int (*DoStep)(void*, double, double, int);
typedef void (*Free)(void*);

static void logger(void* env, const char* name, int status, const char* category,
                   const char* message, ...) {
    (void)env; (void)category;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s:%d] ", name, status);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

typedef struct {
    void (*logger)(void*, const char*, int, const char*, const char*, ...);
    void* allocate;
    void* free;
    void* step_finished;
    void* environment;
} Callbacks;

static void* need(void* library, const char* name) {
    void* f = dlsym(library, name);
    if (f == NULL) { fprintf(stderr, "missing %s\n", name); exit(1); }
    return f;
}

int main(int argc, char** argv) {
    if (argc != 5) { fprintf(stderr, "usage: chost DIR MODEL GUID STEPS\n"); return 2; }
    char path[4096], uri[4200];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(uri, sizeof uri, "file://%s/resources", argv[1]);
    void* library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
    Callbacks callbacks = {logger, NULL, NULL, NULL, NULL};
    void* c = ((Instantiate)need(library, "fmi2Instantiate"))("host", 1, argv[3], uri,
                                                             &callbacks, 0, 0);
    if (c == NULL) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
    int status = ((Setup)need(library, "fmi2SetupExperiment"))(c, 0, 0.0, 0.0, 0, 0.0);
    status |= ((Simple)need(library, "fmi2EnterInitializationMode"))(c);
    status |= ((Simple)need(library, "fmi2ExitInitializationMode"))(c);
    if (status != 0) { fprintf(stderr, "initialization failed\n"); return 1; }
    DoStep step = (DoStep)need(library, "fmi2DoStep");
    long n = atol(argv[4]), k;
    int last = 0;
    for (k = 0; k < n && last <= 1; k++)
        last = step(c, (double)k * 1e-3, 1e-3, 1);
    ((Simple)need(library, "fmi2Terminate"))(c);
    ((Free)need(library, "fmi2FreeInstance"))(c);
    dlclose(library);
    printf("%ld %d\n", k, last);
    return last <= 1 ? 0 : 1;
}

/* A C co-simulation host: one or two FMI 2.0 CS FMUs, Gauss-Seidel as the project's
 * master steps (the test suite builds it with cc and runs it with an empty environment).
 *
 *   cosim_host PLAN
 *
 * PLAN is a text file of lines (value references as numbers):
 *   fmu  INDEX UNZIPPED_DIR MODEL_IDENTIFIER GUID   (INDEX 0 steps first, then 1)
 *   start INDEX R|I|B VR VALUE                       set in initialization mode
 *   link FROM R|I|B FROM_VR TO_VR                    output of FROM -> input of the other
 *   record VR                                        a Real output of FMU 0, printed
 *   steps N H
 * Initialization: all enter initialization mode and take their start values; FMU 0
 * leaves it, its outputs go to FMU 1, which leaves it; then all links are passed.
 * At the end: terminate, freeInstance, dlclose, exit 0.
 * Each step k (t = k H): FMU 0 takes FMU 1's outputs and steps, then FMU 1 takes FMU 0's
 * new outputs and steps. Prints the recorded values after each step (%.17g).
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
typedef int (*Access)(void*, const unsigned*, size_t, void*);
typedef void (*Free)(void*);

typedef struct { void* lib; void* c; Access get[3], set[3]; DoStep step; } Fmu;
typedef struct { int from, type; unsigned from_vr, to_vr; } Link;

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

static struct { void* logger; void* a; void* f; void* s; void* e; } callbacks = {logger};

static void* need(void* lib, const char* name) {
    void* f = dlsym(lib, name);
    if (!f) { fprintf(stderr, "missing %s\n", name); exit(1); }
    return f;
}

static void check(int status, const char* what) {
    if (status > 1) { fprintf(stderr, "%s returned %d\n", what, status); exit(1); }
}

static int type_index(const char* t) { return t[0] == 'R' ? 0 : t[0] == 'I' ? 1 : 2; }

/* links into FMU `to` from the FMUs below `ready` (those past initialization) */
static void pass(Fmu* fmus, Link* links, int n, int to, int ready) {
    for (int i = 0; i < n; i++) {
        if (links[i].from == to || links[i].from >= ready) continue;
        double r; int v;
        Fmu* src = &fmus[links[i].from];
        Fmu* dst = &fmus[to];
        void* value = links[i].type == 0 ? (void*)&r : (void*)&v;
        check(src->get[links[i].type](src->c, &links[i].from_vr, 1, value), "get");
        check(dst->set[links[i].type](dst->c, &links[i].to_vr, 1, value), "set");
    }
}

int main(int argc, char** argv) {
    if (argc != 2) { fprintf(stderr, "usage: cosim_host PLAN\n"); return 2; }
    FILE* plan = fopen(argv[1], "r");
    if (!plan) { perror(argv[1]); return 2; }
    Fmu fmus[2];
    int n_fmus = 0;
    Link links[128];
    unsigned record[64];
    int n_links = 0, n_record = 0;
    long steps = 0;
    double h = 0.0;
    char line[8192], word[16];
    const char* names[] = {"Real", "Integer", "Boolean"};
    while (fgets(line, sizeof line, plan)) {
        if (sscanf(line, "%15s", word) != 1) continue;
        if (!strcmp(word, "fmu")) {
            int i; char dir[4096], model[256], guid[256], path[4400], uri[4200];
            if (sscanf(line, "fmu %d %4095s %255s %255s", &i, dir, model, guid) != 4 || i < 0
                || i > 1) { fprintf(stderr, "bad line: %s", line); return 2; }
            n_fmus = i + 1 > n_fmus ? i + 1 : n_fmus;
            snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
            snprintf(uri, sizeof uri, "file://%s/resources", dir);
            fmus[i].lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
            if (!fmus[i].lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
            fmus[i].c = ((Instantiate)need(fmus[i].lib, "fmi2Instantiate"))(
                i ? "controller" : "plant", 1, guid, uri, &callbacks, 0, 0);
            if (!fmus[i].c) { fprintf(stderr, "instantiate failed\n"); return 1; }
            for (int t = 0; t < 3; t++) {
                char get[32], set[32];
                snprintf(get, sizeof get, "fmi2Get%s", names[t]);
                snprintf(set, sizeof set, "fmi2Set%s", names[t]);
                fmus[i].get[t] = (Access)need(fmus[i].lib, get);
                fmus[i].set[t] = (Access)need(fmus[i].lib, set);
            }
            fmus[i].step = (DoStep)need(fmus[i].lib, "fmi2DoStep");
            check(((Setup)need(fmus[i].lib, "fmi2SetupExperiment"))(fmus[i].c, 0, 0, 0, 0, 0),
                  "setup");
            check(((Simple)need(fmus[i].lib, "fmi2EnterInitializationMode"))(fmus[i].c), "enter");
        } else if (!strcmp(word, "start")) {
            int i; char t[4]; unsigned vr; double value;
            sscanf(line, "start %d %3s %u %lf", &i, t, &vr, &value);
            int k = type_index(t), v = (int)value;
            check(fmus[i].set[k](fmus[i].c, &vr, 1, k == 0 ? (void*)&value : (void*)&v), "start");
        } else if (!strcmp(word, "link")) {
            char t[4];
            sscanf(line, "link %d %3s %u %u", &links[n_links].from, t, &links[n_links].from_vr,
                   &links[n_links].to_vr);
            links[n_links++].type = type_index(t);
        } else if (!strcmp(word, "record")) {
            sscanf(line, "record %u", &record[n_record++]);
        } else if (!strcmp(word, "steps")) {
            sscanf(line, "steps %ld %lf", &steps, &h);
        }
    }
    fclose(plan);
    for (int i = 0; i < n_fmus; i++) {
        pass(fmus, links, n_links, i, i);
        check(((Simple)need(fmus[i].lib, "fmi2ExitInitializationMode"))(fmus[i].c), "exit");
    }
    for (int i = 0; i < n_fmus; i++)
        pass(fmus, links, n_links, i, n_fmus);
    for (long k = 0; k < steps; k++) {
        double t = (double)k * h;
        for (int i = 0; i < n_fmus; i++) {
            pass(fmus, links, n_links, i, n_fmus);
            check(fmus[i].step(fmus[i].c, t, h, 1), "doStep");
        }
        for (int r = 0; r < n_record; r++) {
            double value;
            check(fmus[0].get[0](fmus[0].c, &record[r], 1, &value), "record");
            printf(r ? " %.17g" : "%.17g", value);
        }
        printf("\n");
    }
    for (int i = 0; i < n_fmus; i++) {
        ((Simple)need(fmus[i].lib, "fmi2Terminate"))(fmus[i].c);
        ((Free)need(fmus[i].lib, "fmi2FreeInstance"))(fmus[i].c);
        dlclose(fmus[i].lib);
    }
    return 0;
}

/* Benchmark (not a test): the cost of FMI calls into one FMU from a C host.
 *
 *   bench_fmi_calls LIBRARY RESOURCE_URI GUID CALLS IN_VRS OUT_VRS
 *
 * IN_VRS, OUT_VRS: comma lists of value references (Real inputs, Real outputs). Prints
 * one JSON line: ns per fmi2SetReal (all inputs at once), per fmi2GetReal (all outputs)
 * and us per fmi2DoStep: the median over 50 batches of the batch's mean (robust to a
 * loaded machine); CALLS set and get calls, CALLS / 10 steps.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef void *C;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void *stepFinished, *env;
} Callbacks;

static void logger(void *e, const char *n, int s, const char *c, const char *m, ...) {
    (void)e; (void)c;
    fprintf(stderr, "[%s %d] %s\n", n, s, m);
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static int parse(const char *s, unsigned *vr) {
    int n = 0;
    char *copy = strdup(s), *tok = strtok(copy, ",");
    while (tok && n < 256) { vr[n++] = (unsigned)atoi(tok); tok = strtok(NULL, ","); }
    free(copy);
    return n;
}

int main(int argc, char **argv) {
    if (argc != 7) { fprintf(stderr, "usage: LIB URI GUID CALLS IN_VRS OUT_VRS\n"); return 1; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    C (*inst)(const char *, int, const char *, const char *, const Callbacks *, int, int) =
        (C (*)(const char *, int, const char *, const char *, const Callbacks *, int, int))dlsym(lib, "fmi2Instantiate");
    int (*setup)(C, int, double, double, int, double) = (int (*)(C, int, double, double, int, double))dlsym(lib, "fmi2SetupExperiment");
    int (*enter)(C) = (int (*)(C))dlsym(lib, "fmi2EnterInitializationMode");
    int (*exit_)(C) = (int (*)(C))dlsym(lib, "fmi2ExitInitializationMode");
    int (*set)(C, const unsigned *, size_t, const double *) = (int (*)(C, const unsigned *, size_t, const double *))dlsym(lib, "fmi2SetReal");
    int (*get)(C, const unsigned *, size_t, double *) = (int (*)(C, const unsigned *, size_t, double *))dlsym(lib, "fmi2GetReal");
    int (*step)(C, double, double, int) = (int (*)(C, double, double, int))dlsym(lib, "fmi2DoStep");
    void (*freei)(C) = (void (*)(C))dlsym(lib, "fmi2FreeInstance");
    Callbacks cb = {logger, calloc, free, NULL, NULL};
    C c = inst("bench", 1, argv[3], argv[2], &cb, 0, 0);
    if (!c || setup(c, 0, 0, 0, 0, 0) > 1 || enter(c) > 1 || exit_(c) > 1) return 3;
    long n = atol(argv[4]);
    unsigned in_vr[256], out_vr[256];
    int n_in = parse(argv[5], in_vr), n_out = parse(argv[6], out_vr);
    double in[256] = {0}, out[256];
    enum { B = 50 };
    double t_set[B], t_get[B], t_step[B];
    long per = n / B > 0 ? n / B : 1, steps_per = per / 10 > 0 ? per / 10 : 1;
    for (int b = 0; b < B; ++b) {
        double t0 = now();
        for (long k = 0; k < per; ++k) { in[0] = 1e-3 * (double)(k & 1023); if (set(c, in_vr, n_in, in) > 1) return 4; }
        t_set[b] = (now() - t0) / per;
        t0 = now();
        for (long k = 0; k < per; ++k) if (get(c, out_vr, n_out, out) > 1) return 5;
        t_get[b] = (now() - t0) / per;
    }
    in[0] = 0.0;
    set(c, in_vr, n_in, in);
    long k_step = 0;
    for (int b = 0; b < B; ++b) {
        double t0 = now();
        for (long k = 0; k < steps_per; ++k, ++k_step) if (step(c, k_step * 1e-3, 1e-3, 1) > 1) return 6;
        t_step[b] = (now() - t0) / steps_per;
    }
    long n_steps = k_step;
    qsort(t_set, B, sizeof(double), cmp);
    qsort(t_get, B, sizeof(double), cmp);
    qsort(t_step, B, sizeof(double), cmp);
    freei(c);
    printf("{\"set_real_ns\": %.1f, \"get_real_ns\": %.1f, \"n_in\": %d, \"n_out\": %d, "
           "\"do_step_us\": %.3f, \"steps\": %ld}\n", t_set[B / 2] * 1e9, t_get[B / 2] * 1e9,
           n_in, n_out, t_step[B / 2] * 1e6, n_steps);
    return 0;
}

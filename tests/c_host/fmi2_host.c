/* Minimal FMI 2.0 co-simulation host for the tests: loads one FMU's shared
 * library, steps it with a constant input and prints one output.
 *
 *   fmi2_host LIBRARY RESOURCE_URI GUID INPUT_VR INPUT_VALUE OUTPUT_VR STEPS STEP_SIZE
 *             [CYCLES [INSTANCES]]
 *
 * INPUT_VR -1: no input. CYCLES (default 1) times, INSTANCES (default 1) instances are
 * instantiated, stepped side by side, read (one line per instance and cycle), terminated
 * and freed; the library is unloaded at the end.
 *
 * The FMI 2.0 types and signatures are declared here (no SDK needed).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef int fmi2Status;
typedef int fmi2Boolean;
typedef double fmi2Real;
typedef unsigned int fmi2ValueReference;
typedef const char *fmi2String;

typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*Instantiate_t)(fmi2String, int, fmi2String, fmi2String,
                                     const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*SetupExperiment_t)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real);
typedef fmi2Status (*Simple_t)(fmi2Component);
typedef fmi2Status (*SetGetReal_t)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef void (*Free_t)(fmi2Component);
typedef fmi2Status (*DoStep_t)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    (void)env; (void)category;
    fprintf(stderr, "[%s status %d] %s\n", name, status, message);
}

#define LOAD(T, name) T name = (T)dlsym(lib, "fmi2" #name); \
    if (!name) { fprintf(stderr, "missing fmi2" #name "\n"); return 2; }
#define CHECK(call) do { fmi2Status s_ = (call); if (s_ > 1) { \
    fprintf(stderr, "%s returned %d\n", #call, s_); return 3; } } while (0)

int main(int argc, char **argv) {
    if (argc < 9 || argc > 11) {
        fprintf(stderr, "usage: %s LIB URI GUID IN_VR IN_VALUE OUT_VR STEPS STEP [CYCLES [INSTANCES]]\n",
                argv[0]);
        return 1;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 2; }
    LOAD(Instantiate_t, Instantiate)
    LOAD(SetupExperiment_t, SetupExperiment)
    LOAD(Simple_t, EnterInitializationMode)
    LOAD(Simple_t, ExitInitializationMode)
    LOAD(Simple_t, Terminate)
    LOAD(SetGetReal_t, SetReal)
    LOAD(SetGetReal_t, GetReal)
    LOAD(DoStep_t, DoStep)
    LOAD(Free_t, FreeInstance)
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    long in_vr = atol(argv[4]);
    fmi2ValueReference vr_in = (fmi2ValueReference)(in_vr < 0 ? 0 : in_vr);
    fmi2ValueReference out_vr = (fmi2ValueReference)atoi(argv[6]);
    fmi2Real in_value = atof(argv[5]), h = atof(argv[8]);
    long steps = atol(argv[7]);
    int cycles = argc > 9 ? atoi(argv[9]) : 1, n = argc > 10 ? atoi(argv[10]) : 1;
    if (n < 1 || n > 8 || cycles < 1) { fprintf(stderr, "bad CYCLES or INSTANCES\n"); return 1; }
    for (int cycle = 0; cycle < cycles; ++cycle) {
        fmi2Component c[8];
        char name[64];
        for (int i = 0; i < n; ++i) {
            snprintf(name, sizeof name, "c_host_instance_%d", i);
            c[i] = Instantiate(name, 1 /* fmi2CoSimulation */, argv[3], argv[2], &cb, 0, 0);
            if (!c[i]) { fprintf(stderr, "fmi2Instantiate failed\n"); return 3; }
            CHECK(SetupExperiment(c[i], 0, 0.0, 0.0, 0, 0.0));
            CHECK(EnterInitializationMode(c[i]));
            CHECK(ExitInitializationMode(c[i]));
        }
        for (long k = 0; k < steps; ++k)
            for (int i = 0; i < n; ++i) {
                if (in_vr >= 0) CHECK(SetReal(c[i], &vr_in, 1, &in_value));
                CHECK(DoStep(c[i], k * h, h, 1));
            }
        for (int i = 0; i < n; ++i) {
            fmi2Real out = 0.0;
            CHECK(GetReal(c[i], &out_vr, 1, &out));
            CHECK(Terminate(c[i]));
            FreeInstance(c[i]);
            printf("%.17g\n", out);
        }
    }
    fflush(stdout);
    dlclose(lib);
    return 0;
}

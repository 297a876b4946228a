/* Minimal FMI 2.0 co-simulation host for the tests: loads one FMU's shared
 * library, steps it with a constant input and prints one output.
 *
 *   fmi2_host LIBRARY RESOURCE_URI GUID INPUT_VR INPUT_VALUE OUTPUT_VR STEPS STEP_SIZE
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
    if (argc != 9) {
        fprintf(stderr, "usage: %s LIB URI GUID IN_VR IN_VALUE OUT_VR STEPS STEP\n", argv[0]);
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
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = Instantiate("c_host_instance", 1 /* fmi2CoSimulation */, argv[3], argv[2],
                                  &cb, 0, 0);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 3; }
    fmi2ValueReference in_vr = (fmi2ValueReference)atoi(argv[4]);
    fmi2ValueReference out_vr = (fmi2ValueReference)atoi(argv[6]);
    fmi2Real in_value = atof(argv[5]), h = atof(argv[8]), out = 0.0;
    long steps = atol(argv[7]);
    CHECK(SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0));
    CHECK(EnterInitializationMode(c));
    CHECK(ExitInitializationMode(c));
    for (long k = 0; k < steps; ++k) {
        CHECK(SetReal(c, &in_vr, 1, &in_value));
        CHECK(DoStep(c, k * h, h, 1));
    }
    CHECK(GetReal(c, &out_vr, 1, &out));
    CHECK(Terminate(c));
    printf("%.17g\n", out);
    fflush(stdout);
    return 0;   /* the instance is not freed: see fmi_host.py on pythonfmu 0.7 */
}

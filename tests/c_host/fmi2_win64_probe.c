/* Minimal win64 FMI 2.0 host for tests/test_bridge_win64.py (built with mingw-w64, run
 * under wine): loads one FMU's win64 DLL, prints fmi2GetVersion and fmi2GetTypesPlatform,
 * calls fmi2Instantiate (co-simulation) and prints what the logger received and whether
 * an instance came back.
 *
 *   fmi2_win64_probe DLL RESOURCE_URI GUID
 *
 * No Python is loaded in this process. The FMI 2.0 types are declared here (no SDK).
 */
#include <windows.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *fmi2Component;
typedef int fmi2Status;
typedef const char *fmi2String;
typedef struct {
    void (*logger)(void *, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void logger(void *env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    printf("log %d %s %s: %s\n", status, name ? name : "", category ? category : "",
           message ? message : "");
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: fmi2_win64_probe DLL RESOURCE_URI GUID\n");
        return 2;
    }
    HMODULE lib = LoadLibraryA(argv[1]);
    if (lib == NULL) {
        printf("LoadLibrary failed: %lu\n", (unsigned long)GetLastError());
        return 3;
    }
    const char *(*version)(void) = (const char *(*)(void))(void *)GetProcAddress(lib, "fmi2GetVersion");
    const char *(*platform)(void) =
        (const char *(*)(void))(void *)GetProcAddress(lib, "fmi2GetTypesPlatform");
    fmi2Component (*instantiate)(fmi2String, int, fmi2String, fmi2String,
                                 const fmi2CallbackFunctions *, int, int) =
        (fmi2Component(*)(fmi2String, int, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                          int, int))(void *)GetProcAddress(lib, "fmi2Instantiate");
    if (!version || !platform || !instantiate) {
        printf("missing export\n");
        return 4;
    }
    printf("version %s\nplatform %s\n", version(), platform());
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("probe", 1 /* fmi2CoSimulation */, argv[3], argv[2], &cb, 0, 0);
    printf("instance %s\n", c ? "created" : "refused");
    fflush(stdout);
    return 0;
}

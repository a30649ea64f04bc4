/* The spec's closed loop in C: the controller on the spec's own model as the plant.
 *
 * Prints one CSV row per state: k, t, x..., then the input applied there, u..., and the step's
 * status (empty at the last state). Built with -DIMPC_COUNT_ALLOCATIONS and the linker's
 * --wrap=malloc,calloc,realloc,free (make check), it counts the allocations made while
 * stepping and fails unless there are none.
 */
#include <stdio.h>
#include <stdlib.h>

#include "impc.h"
#include "impc_example.h"

#ifdef IMPC_COUNT_ALLOCATIONS
static long counted = 0;
static int counting = 0;
void *__real_malloc(size_t size);
void *__real_calloc(size_t count, size_t size);
void *__real_realloc(void *ptr, size_t size);
void __real_free(void *ptr);
void *__wrap_malloc(size_t size) { counted += counting; return __real_malloc(size); }
void *__wrap_calloc(size_t count, size_t size) { counted += counting; return __real_calloc(count, size); }
void *__wrap_realloc(void *ptr, size_t size) { counted += counting; return __real_realloc(ptr, size); }
void __wrap_free(void *ptr) { counted += counting && ptr != NULL; __real_free(ptr); }
#endif

int main(void) {
    impc_sizes sizes = impc_problem_sizes();
    impc_workspace *ws = impc_init(0);
    double *x = malloc(sizeof(double) * sizes.n), *next = malloc(sizeof(double) * sizes.n);
    double *u = malloc(sizeof(double) * sizes.q);
    if (ws == NULL || x == NULL || next == NULL || u == NULL) {
        fprintf(stderr, "out of memory\n");
        return 2;
    }
    for (int i = 0; i < sizes.n; i++) x[i] = IMPC_EXAMPLE_X0[i];
    int status = IMPC_CONVERGED, k = 0;
#ifdef IMPC_COUNT_ALLOCATIONS
    counting = 1;
#endif
    for (; k < IMPC_EXAMPLE_STEPS; k++) {
        double t = k * sizes.dt;
        status = impc_step(ws, x, t, NULL, u, NULL);
        printf("%d,%.17g", k, t);
        for (int i = 0; i < sizes.n; i++) printf(",%.17g", x[i]);
        if (status != IMPC_CONVERGED && status != IMPC_MAX_ITERATIONS) {
            printf(",status %d\n", status);
            break;
        }
        for (int i = 0; i < sizes.q; i++) printf(",%.17g", u[i]);
        printf(",%d\n", status);
        impc_plant(ws, x, u, next);
        for (int i = 0; i < sizes.n; i++) x[i] = next[i];
    }
    if (k == IMPC_EXAMPLE_STEPS) {
        printf("%d,%.17g", k, k * sizes.dt);
        for (int i = 0; i < sizes.n; i++) printf(",%.17g", x[i]);
        printf("\n");
    }
#ifdef IMPC_COUNT_ALLOCATIONS
    counting = 0;
    fprintf(stderr, "allocations while stepping: %ld\n", counted);
    if (counted != 0) return 1;
#endif
    impc_free(ws);
    free(x);
    free(next);
    free(u);
    return 0;
}

/* engine_lib.c: the exported entries of the engine's ahead-of-time library
 * (runtime/aot.py loads it; adapters/engine_lib.py builds it).
 *
 * The kernel object (core_kernels.o, built by the native core's compiler) keeps its
 * entries hidden so that a plugin exports nothing of it; this library is loaded by
 * name from Python, so it exports them under its own names. tab: the table of the
 * engine's arrays (4 int64 per array: address, then up to three dimensions). */
#include <stdint.h>

#define UTE_HIDDEN __attribute__((visibility("hidden")))
#define UTE_EXPORT __attribute__((visibility("default")))

UTE_HIDDEN void utk_process(int64_t *tab, int64_t frames, float *out, double *events,
                            int64_t capacity, int64_t n_events);
UTE_HIDDEN int64_t utk_midi(int64_t *tab, const uint8_t *msg, int64_t length,
                            int64_t offset, double *events, int64_t capacity,
                            int64_t n_events);
UTE_HIDDEN void utk_reset(int64_t *tab);
UTE_HIDDEN void utk_init(int64_t *tab);

/* NRT_decref, compiled into the kernels, calls this at a reference count of zero. It
 * never runs: the entries see the engine's arrays as views of the table (no meminfo)
 * and no kernel allocates (as in the native core, plugin/core.c). */
UTE_HIDDEN void NRT_MemInfo_call_dtor(void *meminfo);
void NRT_MemInfo_call_dtor(void *meminfo) { (void)meminfo; }

UTE_EXPORT void ute_process(int64_t *tab, int64_t frames, float *out, double *events,
                            int64_t capacity, int64_t n_events)
{
    utk_process(tab, frames, out, events, capacity, n_events);
}

UTE_EXPORT int64_t ute_midi(int64_t *tab, const uint8_t *msg, int64_t length, int64_t offset,
                            double *events, int64_t capacity, int64_t n_events)
{
    return utk_midi(tab, msg, length, offset, events, capacity, n_events);
}

UTE_EXPORT void ute_reset(int64_t *tab) { utk_reset(tab); }

UTE_EXPORT void ute_init(int64_t *tab) { utk_init(tab); }

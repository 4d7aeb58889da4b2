// KeepFreedMemoryForReuse: tunes glibc malloc for inference. libtorch frees
// and re-allocates the same multi-megabyte activations on every op; with
// glibc's defaults each one is a fresh mmap whose pages fault in zeroed and
// go back to the kernel on free (page faults took a large share of a
// batch-16 tiny forward here). Keeping freed memory in the heap makes
// batch 4 about 1.7x faster per request (docs/BENCHMARKS.md). All threads
// share one arena, so memory freed on another thread (a response encoded
// on a gRPC thread) is reused by the next batch instead of stranded.
// Process-wide: call once at start-up, before the model runs, from main().
#ifndef GCVLA_MODELS_ALLOCATOR_TUNING_H_
#define GCVLA_MODELS_ALLOCATOR_TUNING_H_

namespace gcvla {

// Returns false if glibc refused a setting (the process keeps working).
bool KeepFreedMemoryForReuse();

}  // namespace gcvla

#endif  // GCVLA_MODELS_ALLOCATOR_TUNING_H_

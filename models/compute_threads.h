// SetComputeThreads: the one place that decides how many threads the model's
// math uses, whatever OMP_NUM_THREADS / OPENBLAS_NUM_THREADS say.
//
// libtorch parallelizes its own kernels (and this project's attention
// chunks) on its intra-op OpenMP pool; OpenBLAS, which Debian's libtorch
// calls for every GEMM, has a pthread pool of its own. On a 2-vCPU host the
// two pools spin against each other (sched_yield and kernel time were about
// a third of a batch-16 forward, issue #11), so OpenBLAS is set to one thread
// and libtorch's pool is the only parallelism. Its size is `intra_op_threads`
// (0: one per core); docs/BENCHMARKS.md has the measurement behind the
// server's default of 1.
// Process-wide: call before the model runs (TorchPolicyModel::Load does).
#ifndef GCVLA_MODELS_COMPUTE_THREADS_H_
#define GCVLA_MODELS_COMPUTE_THREADS_H_

namespace gcvla {

struct ComputeThreads {
  int intra_op = 0;  // libtorch's intra-op threads now
  int openblas = 0;  // OpenBLAS's threads now; 0 when it is not loaded
};

// Sets libtorch's intra-op threads (0: one per core) and OpenBLAS's to 1
// (when libtorch's BLAS is OpenBLAS), and returns what is in effect.
ComputeThreads SetComputeThreads(int intra_op_threads);

}  // namespace gcvla

#endif  // GCVLA_MODELS_COMPUTE_THREADS_H_

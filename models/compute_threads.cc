#include "models/compute_threads.h"

#include <ATen/Parallel.h>
#include <dlfcn.h>

#include <algorithm>
#include <thread>

namespace gcvla {
namespace {

// OpenBLAS's C API, looked up at run time: libtorch reaches it through
// libblas.so.3, which may as well be the reference BLAS (no thread pool).
template <typename Function>
Function* OpenBlasFunction(const char* name) {
  return reinterpret_cast<Function*>(dlsym(RTLD_DEFAULT, name));
}

}  // namespace

ComputeThreads SetComputeThreads(int intra_op_threads) {
  const int cores =
      std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  at::set_num_threads(intra_op_threads > 0 ? intra_op_threads : cores);
  ComputeThreads now;
  now.intra_op = at::get_num_threads();
  auto* set_threads = OpenBlasFunction<void(int)>("openblas_set_num_threads");
  auto* get_threads = OpenBlasFunction<int()>("openblas_get_num_threads");
  if (set_threads != nullptr && get_threads != nullptr) {
    set_threads(1);
    now.openblas = get_threads();
  }
  return now;
}

}  // namespace gcvla

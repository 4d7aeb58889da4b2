// SetComputeThreads in a process of its own (the settings are global).
#include "models/compute_threads.h"

#include <ATen/Parallel.h>
#include <gtest/gtest.h>

#include <thread>

namespace gcvla {
namespace {

TEST(ComputeThreadsTest, LibtorchGetsTheCountAndOpenBlasOneThread) {
  const ComputeThreads two = SetComputeThreads(2);
  EXPECT_EQ(two.intra_op, 2);
  EXPECT_EQ(at::get_num_threads(), 2);
  // libtorch's BLAS here is OpenBLAS (deploy/install-deps.sh installs it);
  // its own pool would otherwise start one thread per core.
  EXPECT_EQ(two.openblas, 1);

  const ComputeThreads one = SetComputeThreads(1);
  EXPECT_EQ(one.intra_op, 1);
  EXPECT_EQ(at::get_num_threads(), 1);
  EXPECT_EQ(one.openblas, 1);
}

TEST(ComputeThreadsTest, ZeroMeansOnePerCore) {
  const int cores = static_cast<int>(std::thread::hardware_concurrency());
  EXPECT_EQ(SetComputeThreads(0).intra_op, std::max(cores, 1));
}

}  // namespace
}  // namespace gcvla

#include "models/nn/onednn_runtime.h"

#include <ATen/Parallel.h>

#include "models/nn/torch_includes.h"

namespace gcvla {
namespace {

struct ThreadState {
  dnnl::stream stream{OneDnnCpuEngine()};
  at::Tensor scratchpad = at::empty({0}, at::kByte);
};

ThreadState& ThisThread() {
  thread_local ThreadState state;
  return state;
}

}  // namespace

const dnnl::engine& OneDnnCpuEngine() {
  static const dnnl::engine* const engine =
      new dnnl::engine(dnnl::engine::kind::cpu, 0);
  return *engine;
}

dnnl::stream& OneDnnThreadStream() { return ThisThread().stream; }

void* OneDnnThreadScratchpad(int64_t bytes) {
  ThreadState& thread = ThisThread();
  if (thread.scratchpad.numel() < bytes) {
    thread.scratchpad = at::empty({bytes}, at::kByte);
  }
  return thread.scratchpad.data_ptr();
}

void OneDnnUseTorchThreads() { at::internal::lazy_init_num_threads(); }

void OneDnnExecute(const dnnl::primitive& primitive,
                   const std::unordered_map<int, dnnl::memory>& args) {
  dnnl::stream& stream = OneDnnThreadStream();
  primitive.execute(stream, args);
  stream.wait();
}

}  // namespace gcvla

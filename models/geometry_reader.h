// GeometryReader: learned queries pool the masked GC hidden states once per
// request; then, in each ActionExpert block listed in reader_blocks,
//   h^A <- h^A + Reader_b(h^A, pooled, m_GC)
// by cross-attention whose output projection is zero-initialized, so a
// fresh reader is an exact no-op. Per-row gates implement the reader
// interventions (removed; head or wrist slots only).
// Thread-safety: read-only forward.
#ifndef GCVLA_MODELS_GEOMETRY_READER_H_
#define GCVLA_MODELS_GEOMETRY_READER_H_

#include <vector>

#include "models/model_config.h"
#include "models/nn/attention.h"

namespace gcvla {

// What the ActionExpert needs from the reader, computed once per request.
struct ReaderPrefix {
  std::vector<KeyValue> block_kv;  // one per reader block, over pooled states
  torch::Tensor gate;              // (B, 1, 1): 0 removes the reader update
};

class ReaderBlockImpl : public torch::nn::Module {
 public:
  ReaderBlockImpl(const ModelConfig& config);
  torch::nn::LayerNorm norm{nullptr};
  Attention attn{nullptr};
};
TORCH_MODULE(ReaderBlock);

class GeometryReaderImpl : public torch::nn::Module {
 public:
  explicit GeometryReaderImpl(const ModelConfig& config);

  // gc_hidden: (B, 300, d); slot_mask: (B, 300) bool, m_GC already
  // restricted by the row's reader mode; enabled: (B) bool.
  ReaderPrefix Prepare(const torch::Tensor& gc_hidden,
                       const torch::Tensor& slot_mask,
                       const torch::Tensor& enabled);
  // The residual update of reader block `index` (an index into
  // reader_blocks, not an ActionExpert block number).
  torch::Tensor Update(int index, const torch::Tensor& h,
                       const ReaderPrefix& prefix);

  torch::Tensor queries;  // (R, d)
  Attention pool{nullptr};
  torch::nn::ModuleList blocks{nullptr};
};
TORCH_MODULE(GeometryReader);

}  // namespace gcvla

#endif  // GCVLA_MODELS_GEOMETRY_READER_H_

#include "models/geometry_reader.h"

#include "models/nn/transformer_block.h"

namespace gcvla {

ReaderBlockImpl::ReaderBlockImpl(const ModelConfig& config) {
  norm = register_module("norm", MakeLayerNorm(config.action_hidden_dim));
  attn = register_module(
      "attn", Attention(config.action_hidden_dim, config.vlm_hidden_dim,
                        config.action_num_heads));
}

GeometryReaderImpl::GeometryReaderImpl(const ModelConfig& config) {
  const int64_t d = config.vlm_hidden_dim;
  queries = register_parameter("queries",
                               torch::zeros({config.reader_num_queries, d}));
  pool = register_module("pool", Attention(d, d, config.vlm_num_heads));
  blocks = register_module("blocks", torch::nn::ModuleList());
  for (size_t i = 0; i < config.reader_blocks.size(); ++i) {
    blocks->push_back(ReaderBlock(config));
  }
}

ReaderPrefix GeometryReaderImpl::Prepare(const torch::Tensor& gc_hidden,
                                         const torch::Tensor& slot_mask,
                                         const torch::Tensor& enabled) {
  const int64_t batch = gc_hidden.size(0);
  // A row with no readable slot is gated off; give its softmax one key so
  // the (discarded) pooling stays finite.
  const torch::Tensor has_slot = slot_mask.any(1);
  const torch::Tensor safe_mask =
      at::where(has_slot.unsqueeze(1), slot_mask, at::ones_like(slot_mask));
  const torch::Tensor pooled = pool(
      queries.unsqueeze(0).expand({batch, queries.size(0), queries.size(1)}),
      gc_hidden, KeyBias(safe_mask));
  ReaderPrefix prefix;
  for (const auto& block : *blocks) {
    prefix.block_kv.push_back(
        block->as<ReaderBlockImpl>()->attn->ProjectKeyValue(pooled));
  }
  prefix.gate = enabled.logical_and(has_slot)
                    .to(gc_hidden.scalar_type())
                    .view({batch, 1, 1});
  return prefix;
}

torch::Tensor GeometryReaderImpl::Update(int index, const torch::Tensor& h,
                                         const ReaderPrefix& prefix) {
  auto* block = blocks[index]->as<ReaderBlockImpl>();
  return prefix.gate * block->attn->Attend(block->norm(h),
                                           prefix.block_kv[index],
                                           torch::Tensor());
}

}  // namespace gcvla

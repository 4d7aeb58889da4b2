// The two layout changes of multi-head attention, as plain loops: libtorch
// 1.13's strided copy (permute + contiguous) and its fp32 -> bf16
// conversion ran at a few hundred MB/s here and cost more than the
// attention products of the VLM (profiled on small at batch 16). Both
// move rows of head_dim contiguous values, and SplitHeads converts and
// scales on the way. The values equal the torch ops' bit for bit (bf16
// rounded to nearest even, as Tensor::to, by the package reader's
// FloatToBf16Bits; a NaN stays a NaN). Unrecorded: for tensors that
// require grad, use the torch ops.
// Thread-safety: pure functions; they run on libtorch's intra-op threads.
#ifndef GCVLA_MODELS_NN_HEADS_LAYOUT_H_
#define GCVLA_MODELS_NN_HEADS_LAYOUT_H_

#include <cstdint>
#include <vector>

#include "models/nn/torch_includes.h"

namespace gcvla {

// t: (B, S, parts * heads * Dh) fp32 -> `parts` tensors of (B, heads, S,
// Dh), each contiguous, in `type` (fp32 or bf16). The first part is
// multiplied by first_scale in fp32 before any rounding (the softmax scale
// of the queries). Throws c10::Error for a t that is not fp32 with a last
// dimension divisible by parts * heads.
std::vector<torch::Tensor> SplitHeads(const torch::Tensor& t, int64_t parts,
                                      int64_t heads, at::ScalarType type,
                                      float first_scale = 1.0f);

// heads_out: (B * heads, T, Dh) fp32 -> (B, T, heads * Dh), contiguous.
torch::Tensor MergeHeads(const torch::Tensor& heads_out, int64_t batch,
                         int64_t heads);

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_HEADS_LAYOUT_H_

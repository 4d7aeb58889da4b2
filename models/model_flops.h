// RequestFlops: the matmul work of ONE request (one replan) of the GC-VLA +
// GCRF network, computed from a ModelConfig alone, so benchmarks can turn
// requests/s into achieved GFLOP/s. Plain arithmetic, torch-free.
// Thread-safety: pure functions; call from anywhere.
//
// What is counted, and how:
// - Every GEMM at 2*M*N*K: each Linear (2 * rows * in * out, bias adds not
//   counted), the patch-embedding conv as the GEMM it is (rows = 3 views x
//   patches per view, K = 3 * patch_size^2), the attention scores Q K^T and
//   the product softmax(scores) V (2 * 2 * query_rows * key_rows * width,
//   summed over heads), and the GC head's expected-change product
//   probs (300 x K) x codebook (K x d_gc) when the package has a codebook.
// - Not counted: embeddings (lookups), softmax, LayerNorm, GELU, tanh,
//   masking, adds, means, the sinusoidal time embedding.
// - Masked work is counted: the VLM runs the full sequence of
//   vlm_sequence_length() tokens (max_text_tokens text + 1 state + 3 views x
//   patches + 300 GC queries) whatever the padding or missing views, and the
//   attention products run over all of them.
// - Per request = the batch-1 figure. The only term that does not scale
//   with the batch is the ActionExpert time MLP (one row per flow step per
//   batch, shared by its rows); it is counted as one row per request, which
//   overcounts a batch of B by (B-1)/B x 4 * d_a^2 per step: under 0.1 % of
//   a request's total for the shipped configs.
// - GCRF runs for every request whatever its mode (the mode only decides
//   whether the correction is applied), with the value head evaluated twice:
//   Q(c, mu) and Q(c, 0).
#ifndef GCVLA_MODELS_MODEL_FLOPS_H_
#define GCVLA_MODELS_MODEL_FLOPS_H_

#include <cstdint>

#include "models/model_config.h"

namespace gcvla {

// FLOPs as doubles: every count is an integer well below 2^53, so sums of
// these are exact.
struct RequestFlops {
  // Once per request: the VLM (state projection, patch embedding, backbone
  // and GC extension blocks), the GC head, the GeometryReader's pooling
  // attention and its blocks' key/value projections, and the ActionExpert's
  // state projection and cross-attention key/value projections of the
  // prefix.
  double prefix = 0;
  // The GC head's share of `prefix`. It is run by GcvlaPolicy::Integrate,
  // not EncodePrefix, so a benchmark timing the two halves apart moves it.
  double gc_head = 0;
  // One ActionExpert::Velocity evaluation: in_proj, time MLP, every block's
  // self-attention, cross-attention queries/products/output (keys and
  // values are in `prefix`), the reader cross-attention on reader blocks,
  // the MLP, and out_proj.
  double flow_step = 0;
  int flow_steps = 0;  // N evaluations per request
  // Context projections (base, gc, flow history), router, residual policy
  // and the value head twice.
  double gcrf = 0;

  double total() const { return prefix + flow_steps * flow_step + gcrf; }
};

RequestFlops CountRequestFlops(const ModelConfig& config);

// One VLM transformer block (backbone and GC extension blocks are the same
// shape) over the full sequence: q/k/v/out projections, the two attention
// products and the MLP.
double VlmBlockFlops(const ModelConfig& config);

}  // namespace gcvla

#endif  // GCVLA_MODELS_MODEL_FLOPS_H_

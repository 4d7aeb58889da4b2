// Attention: multi-head (cross- or self-) attention with q/k/v/out
// projections, split so that keys/values of a fixed context (the VLM prefix,
// the reader's pooled GC states) are projected once and reused.
//
// Layout for throughput (the math is the paper's; only the order of work
// differs): the q/k/v weights are views into one fused (3d, d) matrix (k/v
// into a (2d, d_ctx) one for cross-attention), so a self-attention block runs
// one projection GEMM and a context one K/V GEMM. Keys and values are kept
// contiguous per head, (B, heads, S, head_dim), so the 10 flow steps reuse
// them without copies. The softmax scale is applied to Q; masks arrive as an
// additive key bias built once per batch (KeyBias). Scores are computed in
// chunks of (row, head) pairs small enough to stay in cache, and the chunks
// run on libtorch's intra-op threads. The heads are split (and the queries
// scaled) and merged by plain loops (models/nn/heads_layout.h).
//
// Where oneDNN runs at AVX-512 (and, in fp32, Fp32AttentionOnOneDnn),
// both products and the softmax run on OneDnnAttention, a chunk of pairs
// per call, one row's heads per call where a key bias applies. When the
// projections are held in bf16 (SetMatmulPrecision), the products run in
// bf16 with fp32 scores and softmax, the probabilities rounded to bf16 for
// the value product; the queries, keys and values are split straight into
// bf16, so projected keys and values (ProjectKeyValue: the prefix the flow
// steps reuse) are held in bf16, the operand type. Elsewhere libtorch's
// bmm and softmax run them (Bf16Products for bf16).
//
// Under grad mode, with queries that require grad (the guided flow steps of
// real-time chunking), the queries keep fp32 and the same products run on
// the calling thread so that autograd can record them: on oneDNN as an
// autograd function whose forward is OneDnnProducts (the same values, bit
// for bit) and whose backward is torch's fp32 derivative; elsewhere as
// torch's own ops out of place (RecordedScores; the same values).
//
// Thread-safety: forward calls are read-only on the weights; safe to call
// from several threads at once.
#ifndef GCVLA_MODELS_NN_ATTENTION_H_
#define GCVLA_MODELS_NN_ATTENTION_H_

#include "models/nn/linear.h"
#include "models/nn/torch_includes.h"

namespace gcvla {

// Projected keys and values, (B, heads, S, head_dim) each, contiguous; fp32,
// or bf16 from an Attention whose projections are held in bf16.
struct KeyValue {
  torch::Tensor key;
  torch::Tensor value;
};

// The additive form of a key mask: (B, S) bool (true = may attend) ->
// (B, 1, 1, S) float, 0 where a key may be attended and -inf where not.
// Every row must keep at least one key.
torch::Tensor KeyBias(const torch::Tensor& key_mask);

class AttentionImpl : public torch::nn::Module {
 public:
  // Queries come from `query_dim` features, keys/values from `context_dim`
  // features; the inner width is query_dim, split over num_heads.
  AttentionImpl(int64_t query_dim, int64_t context_dim, int64_t num_heads);

  KeyValue ProjectKeyValue(const torch::Tensor& context);
  // x: (B, T, query_dim); key_bias: KeyBias() of the keys, or an undefined
  // tensor when every key may be attended.
  torch::Tensor Attend(const torch::Tensor& x, const KeyValue& kv,
                       const torch::Tensor& key_bias);
  // Attention of x over itself (query_dim == context_dim): one fused
  // projection for q, k and v.
  torch::Tensor SelfAttend(const torch::Tensor& x,
                           const torch::Tensor& key_bias);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& context,
                        const torch::Tensor& key_bias) {
    return Attend(x, ProjectKeyValue(context), key_bias);
  }

  // Re-points q/k/v_proj's weights and biases at the fused matrices. The
  // constructor does it; call it again after moving the module to another
  // device (Module::to gives each parameter storage of its own).
  void FuseProjections();

  Linear q_proj{nullptr}, k_proj{nullptr}, v_proj{nullptr}, out_proj{nullptr};

 private:
  // (B, S, parts * H * Dh) fp32 -> parts tensors of (B, H, S, Dh),
  // contiguous, in OperandType() (fp32 where recorded), the first part
  // multiplied by the softmax scale when `queries`.
  std::vector<torch::Tensor> Heads(const torch::Tensor& t, int64_t parts,
                                   bool queries) const;
  // The type both attention products multiply: the projections'.
  at::ScalarType OperandType() const;
  torch::Tensor AttendHeads(const torch::Tensor& q, const KeyValue& kv,
                            const torch::Tensor& key_bias);
  torch::Tensor MergeHeads(const torch::Tensor& heads, int64_t batch,
                           int64_t queries) const;
  // AttendHeads' products on OneDnnAttention, in the weights' type;
  // key_bias as AttendHeads takes it, (B, 1, 1, S) or undefined.
  void OneDnnProducts(const torch::Tensor& q3, const torch::Tensor& k3,
                      const torch::Tensor& v3, const torch::Tensor& key_bias,
                      int64_t chunk, torch::Tensor& heads) const;
  // AttendHeads' products in bf16 (the model holds its weights in bf16),
  // into heads (B*H, T, Dh) fp32.
  void Bf16Products(const torch::Tensor& q3, const torch::Tensor& k3,
                    const torch::Tensor& v3, const torch::Tensor& bias3,
                    int64_t chunk, torch::Tensor& heads) const;
  class RecordedOneDnn;  // OneDnnProducts recorded by autograd
  // AttendHeads for queries that require grad, where attention does not
  // run on oneDNN: (B*H, T, Dh).
  torch::Tensor RecordedScores(const torch::Tensor& q3, const torch::Tensor& k3,
                               const torch::Tensor& v3,
                               const torch::Tensor& bias3, int64_t chunk) const;

  int64_t num_heads_;
  int64_t head_dim_;
  double scale_;
  bool self_fusable_;
  // Rows [q; k; v] (self_fusable_) or [k; v]; q/k/v_proj's parameters are
  // views into these.
  torch::Tensor fused_weight_, fused_bias_;
  torch::Tensor kv_weight_, kv_bias_;  // the [k; v] rows of fused_*
};
TORCH_MODULE(Attention);

// Fuses the projections of every Attention in `module` (after Module::to).
void FuseAttentionProjections(torch::nn::Module& module);

// Mlp: fc1 -> GELU (tanh approximation off) -> fc2.
class MlpImpl : public torch::nn::Module {
 public:
  MlpImpl(int64_t dim, int64_t hidden_dim, int64_t out_dim);
  torch::Tensor forward(const torch::Tensor& x);
  Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(Mlp);

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_ATTENTION_H_

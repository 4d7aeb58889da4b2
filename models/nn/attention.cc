#include "models/nn/attention.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "models/nn/fp32_matmul.h"
#include "models/nn/heads_layout.h"
#include "models/nn/onednn_attention.h"
#include "models/nn/onednn_matmul.h"

namespace gcvla {
namespace {

// Most bytes of attention scores one chunk of (row, head) pairs holds, so
// that the scores, their softmax and the value product stay in a core's
// cache. Measured on tiny at batch 16 (inprocess_bench, one thread): 64 KiB
// to 4 MiB within noise of each other, no chunking (the whole batch's
// scores at once, 37 MB per VLM layer) about 12 % slower; small did not
// care.
constexpr int64_t kScoresChunkBytes = 256 << 10;

}  // namespace

// OneDnnProducts under autograd: the forward is OneDnnProducts itself (so
// a recorded pass gives the values an unrecorded one does, bit for bit,
// the operands rounded to bf16 inside it for a bf16 model), the backward
// the fp32 derivative of softmax(q k^T + bias) v in torch's ops, the
// probabilities recomputed from the saved operands (widened to fp32).
class AttentionImpl::RecordedOneDnn
    : public torch::autograd::Function<RecordedOneDnn> {
 public:
  static at::Tensor forward(torch::autograd::AutogradContext* ctx,
                            const at::Tensor& q3, const at::Tensor& k3,
                            const at::Tensor& v3, const at::Tensor* key_bias,
                            const at::Tensor* bias3, int64_t chunk,
                            const AttentionImpl* self) {
    // The biases never require grad, and autograd takes no undefined
    // tensor as an input: they come by pointer.
    ctx->save_for_backward({q3, k3, v3});
    ctx->saved_data["bias3"] = *bias3;
    at::NoGradGuard no_grad;
    const at::ScalarType operand = self->OperandType();
    at::Tensor heads = at::empty(q3.sizes(), q3.options().dtype(at::kFloat));
    self->OneDnnProducts(q3.to(operand), k3.to(operand), v3.to(operand),
                         *key_bias, chunk, heads);
    return heads;
  }
  static torch::autograd::variable_list backward(
      torch::autograd::AutogradContext* ctx,
      torch::autograd::variable_list grads) {
    const torch::autograd::variable_list saved = ctx->get_saved_variables();
    const at::Tensor q = saved[0].to(at::kFloat);
    const at::Tensor k = saved[1].to(at::kFloat);
    const at::Tensor v = saved[2].to(at::kFloat);
    const at::Tensor bias3 = ctx->saved_data["bias3"].toTensor();
    const at::Tensor& grad_heads = grads[0];
    at::Tensor scores = at::bmm(q, k.transpose(1, 2));
    if (bias3.defined()) scores.add_(bias3);
    const at::Tensor p = at::_softmax(scores, -1, /*half_to_float=*/false);
    // heads = p v; p = softmax(scores): d scores = p (d p - rowsum(d p p)).
    const at::Tensor grad_p = at::bmm(grad_heads, v.transpose(1, 2));
    const at::Tensor grad_scores =
        p * (grad_p - (grad_p * p).sum(-1, /*keepdim=*/true));
    at::Tensor grad_q, grad_k, grad_v;
    if (ctx->needs_input_grad(0)) grad_q = at::bmm(grad_scores, k);
    if (ctx->needs_input_grad(1)) {
      grad_k =
          at::bmm(grad_scores.transpose(1, 2), q).to(saved[1].scalar_type());
    }
    if (ctx->needs_input_grad(2)) {
      grad_v =
          at::bmm(p.transpose(1, 2), grad_heads).to(saved[2].scalar_type());
    }
    return {grad_q,       grad_k,       grad_v,      at::Tensor(),
            at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

torch::Tensor KeyBias(const torch::Tensor& key_mask) {
  return at::zeros(key_mask.sizes(), key_mask.options().dtype(torch::kFloat32))
      .masked_fill_(key_mask.logical_not(),
                    -std::numeric_limits<float>::infinity())
      .view({key_mask.size(0), 1, 1, key_mask.size(1)});
}

AttentionImpl::AttentionImpl(int64_t query_dim, int64_t context_dim,
                             int64_t num_heads)
    : num_heads_(num_heads),
      head_dim_(query_dim / num_heads),
      scale_(1.0 / std::sqrt(double(query_dim / num_heads))),
      self_fusable_(query_dim == context_dim) {
  TORCH_CHECK(query_dim % num_heads == 0, "query_dim ", query_dim,
              " not divisible by num_heads ", num_heads);
  q_proj = register_module("q_proj", Linear(query_dim, query_dim));
  k_proj = register_module("k_proj", Linear(context_dim, query_dim));
  v_proj = register_module("v_proj", Linear(context_dim, query_dim));
  out_proj = register_module("out_proj", Linear(query_dim, query_dim));
  FuseProjections();
}

void AttentionImpl::FuseProjections() {
  torch::NoGradGuard no_grad;
  std::vector<Linear> parts;
  if (self_fusable_) parts.push_back(q_proj);
  parts.push_back(k_proj);
  parts.push_back(v_proj);
  std::vector<torch::Tensor> weights, biases;
  for (const Linear& part : parts) {
    weights.push_back(part->weight);
    biases.push_back(part->bias);
  }
  fused_weight_ = at::cat(weights, 0);
  fused_bias_ = at::cat(biases, 0);
  int64_t row = 0;
  for (Linear& part : parts) {
    const int64_t rows = part->weight.size(0);
    part->weight.set_data(fused_weight_.narrow(0, row, rows));
    part->bias.set_data(fused_bias_.narrow(0, row, rows));
    row += rows;
  }
  const int64_t q_rows = self_fusable_ ? q_proj->weight.size(0) : 0;
  kv_weight_ = fused_weight_.narrow(0, q_rows, row - q_rows);
  kv_bias_ = fused_bias_.narrow(0, q_rows, row - q_rows);
}

std::vector<torch::Tensor> AttentionImpl::Heads(const torch::Tensor& t,
                                                int64_t parts,
                                                bool queries) const {
  // (B, S, parts*H*Dh) -> (parts, B, H, S, Dh), the queries (the first
  // part, when `queries`) scaled. Recorded: torch's ops, one copy for all
  // parts (an output of unbind may not be modified in place under
  // autograd, so the scale is out of place).
  if (t.requires_grad()) {
    std::vector<torch::Tensor> split =
        t.view({t.size(0), t.size(1), parts, num_heads_, head_dim_})
            .permute({2, 0, 3, 1, 4})
            .contiguous()
            .unbind(0);
    if (queries) split[0] = split[0].mul(scale_);
    return split;
  }
  return SplitHeads(t, parts, num_heads_, OperandType(),
                    queries ? static_cast<float>(scale_) : 1.0f);
}

at::ScalarType AttentionImpl::OperandType() const {
  return fused_weight_.scalar_type();
}

KeyValue AttentionImpl::ProjectKeyValue(const torch::Tensor& context) {
  // With bf16 weights the keys and values are held in bf16, the operand
  // type of both products: the same values in half the memory, and the
  // prefix's reuse over the flow steps converts nothing.
  std::vector<torch::Tensor> kv =
      Heads(ApplyLinear(context, kv_weight_, kv_bias_), 2, /*queries=*/false);
  return {kv[0], kv[1]};
}

torch::Tensor AttentionImpl::Attend(const torch::Tensor& x, const KeyValue& kv,
                                    const torch::Tensor& key_bias) {
  return out_proj(
      AttendHeads(Heads(q_proj(x), 1, /*queries=*/true)[0], kv, key_bias));
}

torch::Tensor AttentionImpl::SelfAttend(const torch::Tensor& x,
                                        const torch::Tensor& key_bias) {
  TORCH_CHECK(self_fusable_, "SelfAttend needs query_dim == context_dim");
  std::vector<torch::Tensor> qkv =
      Heads(ApplyLinear(x, fused_weight_, fused_bias_), 3, /*queries=*/true);
  return out_proj(AttendHeads(qkv[0], {qkv[1], qkv[2]}, key_bias));
}

torch::Tensor AttentionImpl::AttendHeads(const torch::Tensor& q,
                                         const KeyValue& kv,
                                         const torch::Tensor& key_bias) {
  const int64_t batch = q.size(0);
  const int64_t queries = q.size(2);
  const int64_t keys = kv.key.size(2);
  const int64_t pairs = batch * num_heads_;
  const torch::Tensor q3 = q.view({pairs, queries, head_dim_});
  const torch::Tensor k3 = kv.key.view({pairs, keys, head_dim_});
  const torch::Tensor v3 = kv.value.view({pairs, keys, head_dim_});
  // (pairs, 1, S): one row of the bias per pair, a copy that only the
  // torch kernels and the recorded paths read (OneDnnProducts takes
  // key_bias as it is).
  const auto pair_bias = [&]() -> torch::Tensor {
    if (!key_bias.defined()) return {};
    return key_bias.expand({batch, num_heads_, 1, keys})
        .reshape({pairs, 1, keys});
  };
  const int64_t pair_bytes =
      queries * keys * static_cast<int64_t>(sizeof(float));
  const int64_t chunk = std::max<int64_t>(1, kScoresChunkBytes / pair_bytes);
  const bool bf16 = OperandType() == at::kBFloat16;
  const bool on_onednn =
      bf16 ? OneDnnMatmul::RunsAvx512Here() : Fp32AttentionOnOneDnn();
  if (q.requires_grad()) {
    const torch::Tensor bias3 = pair_bias();
    return MergeHeads(on_onednn ? RecordedOneDnn::apply(q3, k3, v3, &key_bias,
                                                        &bias3, chunk, this)
                                : RecordedScores(q3, k3, v3, bias3, chunk),
                      batch, queries);
  }
  torch::Tensor heads =
      at::empty({pairs, queries, head_dim_}, q.options().dtype(at::kFloat));
  if (on_onednn) {
    OneDnnProducts(q3, k3, v3, key_bias, chunk, heads);
    return MergeHeads(heads, batch, queries);
  }
  const torch::Tensor bias3 = pair_bias();
  if (bf16) {
    Bf16Products(q3, k3, v3, bias3, chunk, heads);
    return MergeHeads(heads, batch, queries);
  }
  at::parallel_for(0, pairs, chunk, [&](int64_t begin, int64_t end) {
    for (int64_t first = begin; first < end; first += chunk) {
      const int64_t n = std::min(chunk, end - first);
      torch::Tensor scores = at::bmm(q3.narrow(0, first, n),
                                     k3.narrow(0, first, n).transpose(1, 2));
      if (bias3.defined()) scores.add_(bias3.narrow(0, first, n));
      at::_softmax_out(scores, scores, -1, /*half_to_float=*/false);
      torch::Tensor out = heads.narrow(0, first, n);
      at::bmm_out(out, scores, v3.narrow(0, first, n));
    }
  });
  return MergeHeads(heads, batch, queries);
}

torch::Tensor AttentionImpl::MergeHeads(const torch::Tensor& heads,
                                        int64_t batch, int64_t queries) const {
  // (B*H, T, Dh) -> (B, T, H*Dh)
  if (heads.requires_grad()) {
    return heads.view({batch, num_heads_, queries, head_dim_})
        .transpose(1, 2)
        .reshape({batch, queries, num_heads_ * head_dim_});
  }
  return gcvla::MergeHeads(heads, batch, num_heads_);
}

void AttentionImpl::Bf16Products(const torch::Tensor& q3,
                                 const torch::Tensor& k3,
                                 const torch::Tensor& v3,
                                 const torch::Tensor& bias3, int64_t chunk,
                                 torch::Tensor& heads) const {
  // AttendHeads' chunks with both products in bf16 (fp32 accumulation):
  // the scores come back as bf16 and are widened before the bias, the
  // softmax and its statistics, all fp32; the probabilities are rounded to
  // bf16 for the value product, whose result is widened into `heads`.
  const torch::Tensor q = q3.to(at::kBFloat16);
  const torch::Tensor k = k3.to(at::kBFloat16);
  const torch::Tensor v = v3.to(at::kBFloat16);
  at::parallel_for(0, q3.size(0), chunk, [&](int64_t begin, int64_t end) {
    for (int64_t first = begin; first < end; first += chunk) {
      const int64_t n = std::min(chunk, end - first);
      torch::Tensor scores =
          at::bmm(q.narrow(0, first, n), k.narrow(0, first, n).transpose(1, 2))
              .to(at::kFloat);
      if (bias3.defined()) scores.add_(bias3.narrow(0, first, n));
      at::_softmax_out(scores, scores, -1, /*half_to_float=*/false);
      heads.narrow(0, first, n)
          .copy_(at::bmm(scores.to(at::kBFloat16), v.narrow(0, first, n)));
    }
  });
}

void AttentionImpl::OneDnnProducts(const torch::Tensor& q3,
                                   const torch::Tensor& k3,
                                   const torch::Tensor& v3,
                                   const torch::Tensor& key_bias, int64_t chunk,
                                   torch::Tensor& heads) const {
  // OneDnnAttention takes one key bias per call, so with a bias a chunk
  // holds heads of one row only.
  const at::ScalarType operand = fused_weight_.scalar_type();
  const torch::Tensor q = q3.to(operand).contiguous();
  const torch::Tensor k = k3.to(operand).contiguous();
  const torch::Tensor v = v3.to(operand).contiguous();
  const torch::Tensor bias =
      key_bias.defined() ? key_bias.contiguous() : key_bias;
  const int64_t pairs = q.size(0);
  const int64_t per_call = bias.defined() ? std::min(chunk, num_heads_) : chunk;
  const auto attend = [&](int64_t first, int64_t n) {
    torch::Tensor out = heads.narrow(0, first, n);
    torch::Tensor row_bias;  // a (1, 1, 1, S) key_bias serves every row
    if (bias.defined()) {
      row_bias = bias[bias.size(0) == 1 ? 0 : first / num_heads_];
    }
    OneDnnAttention::Shared().Attend(q.narrow(0, first, n),
                                     k.narrow(0, first, n),
                                     v.narrow(0, first, n), row_bias, out);
  };
  if (!bias.defined()) {
    at::parallel_for(0, pairs, per_call, [&](int64_t begin, int64_t end) {
      for (int64_t first = begin; first < end; first += per_call) {
        attend(first, std::min(per_call, end - first));
      }
    });
    return;
  }
  at::parallel_for(0, pairs / num_heads_, 1, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      for (int64_t head = 0; head < num_heads_; head += per_call) {
        attend(row * num_heads_ + head, std::min(per_call, num_heads_ - head));
      }
    }
  });
}

torch::Tensor AttentionImpl::RecordedScores(const torch::Tensor& q3,
                                            const torch::Tensor& k3,
                                            const torch::Tensor& v3,
                                            const torch::Tensor& bias3,
                                            int64_t chunk) const {
  // AttendHeads' chunks and kernels, out of place and on this thread (grad
  // mode is thread-local), so autograd records them; the same values. Keys
  // and values held in bf16 (ProjectKeyValue) are widened: these products
  // run in fp32.
  const torch::Tensor k = k3.to(q3.scalar_type());
  const torch::Tensor v = v3.to(q3.scalar_type());
  std::vector<torch::Tensor> parts;
  for (int64_t first = 0; first < q3.size(0); first += chunk) {
    const int64_t n = std::min(chunk, q3.size(0) - first);
    torch::Tensor scores =
        at::bmm(q3.narrow(0, first, n), k.narrow(0, first, n).transpose(1, 2));
    if (bias3.defined()) scores = scores + bias3.narrow(0, first, n);
    parts.push_back(at::bmm(at::_softmax(scores, -1, /*half_to_float=*/false),
                            v.narrow(0, first, n)));
  }
  return parts.size() == 1 ? parts[0] : at::cat(parts, 0);
}

void FuseAttentionProjections(torch::nn::Module& module) {
  for (const std::shared_ptr<torch::nn::Module>& child : module.modules()) {
    if (auto* attention = child->as<AttentionImpl>()) {
      attention->FuseProjections();
    }
  }
}

MlpImpl::MlpImpl(int64_t dim, int64_t hidden_dim, int64_t out_dim) {
  fc1 = register_module("fc1", Linear(dim, hidden_dim));
  fc2 = register_module("fc2", Linear(hidden_dim, out_dim));
}

torch::Tensor MlpImpl::forward(const torch::Tensor& x) {
  return fc2(ApplyLinearGelu(x, fc1->weight, fc1->bias, fc2->weight));
}

}  // namespace gcvla

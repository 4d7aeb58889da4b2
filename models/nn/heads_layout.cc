#include "models/nn/heads_layout.h"

#include <ATen/Parallel.h>

#include <cstring>

#include "models/package/half_float.h"

namespace gcvla {
namespace {

// Rows per parallel_for grain: about 64 KiB of fp32 at Dh = 32.
constexpr int64_t kRowsPerGrain = 512;

inline void Store(const float* from, float scale, int64_t n, float* to) {
  if (scale == 1.0f) {
    std::memcpy(to, from, n * sizeof(float));
    return;
  }
  for (int64_t i = 0; i < n; ++i) to[i] = from[i] * scale;
}

inline void Store(const float* from, float scale, int64_t n, at::BFloat16* to) {
  for (int64_t i = 0; i < n; ++i) to[i].x = FloatToBf16Bits(from[i] * scale);
}

template <typename T>
void Split(const torch::Tensor& t, int64_t parts, int64_t heads,
           float first_scale, std::vector<torch::Tensor>& out) {
  const int64_t batch = t.size(0), seq = t.size(1);
  const int64_t head_dim = t.size(2) / (parts * heads);
  const float* src = t.data_ptr<float>();
  std::vector<T*> dst;
  for (torch::Tensor& part : out) dst.push_back(part.data_ptr<T>());
  // One (b, s) row of t holds parts x heads runs of head_dim values; run
  // (p, h) goes to part p at ((b * heads + h) * seq + s) * head_dim.
  at::parallel_for(0, batch * seq, kRowsPerGrain / (parts * heads) + 1,
                   [&](int64_t begin, int64_t end) {
                     for (int64_t row = begin; row < end; ++row) {
                       const int64_t b = row / seq, s = row % seq;
                       const float* from = src + row * parts * heads * head_dim;
                       for (int64_t p = 0; p < parts; ++p) {
                         const float scale = p == 0 ? first_scale : 1.0f;
                         for (int64_t h = 0; h < heads; ++h, from += head_dim) {
                           Store(
                               from, scale, head_dim,
                               dst[p] + ((b * heads + h) * seq + s) * head_dim);
                         }
                       }
                     }
                   });
}

}  // namespace

std::vector<torch::Tensor> SplitHeads(const torch::Tensor& t, int64_t parts,
                                      int64_t heads, at::ScalarType type,
                                      float first_scale) {
  TORCH_CHECK(t.scalar_type() == at::kFloat && t.dim() == 3 &&
                  t.size(2) % (parts * heads) == 0,
              "SplitHeads: want fp32 (B, S, ", parts, " x ", heads,
              " x head_dim), got ", t.scalar_type(), " ", t.sizes());
  TORCH_CHECK(type == at::kFloat || type == at::kBFloat16,
              "SplitHeads: fp32 or bf16 parts, not ", type);
  const torch::Tensor rows = t.contiguous();
  const int64_t head_dim = t.size(2) / (parts * heads);
  std::vector<torch::Tensor> out;
  for (int64_t p = 0; p < parts; ++p) {
    out.push_back(at::empty({t.size(0), heads, t.size(1), head_dim},
                            t.options().dtype(type)));
  }
  if (type == at::kFloat) {
    Split<float>(rows, parts, heads, first_scale, out);
  } else {
    Split<at::BFloat16>(rows, parts, heads, first_scale, out);
  }
  return out;
}

torch::Tensor MergeHeads(const torch::Tensor& heads_out, int64_t batch,
                         int64_t heads) {
  TORCH_CHECK(heads_out.scalar_type() == at::kFloat && heads_out.dim() == 3 &&
                  heads_out.size(0) == batch * heads,
              "MergeHeads: want fp32 (", batch, " x ", heads,
              ", T, head_dim), got ", heads_out.scalar_type(), " ",
              heads_out.sizes());
  const torch::Tensor in = heads_out.contiguous();
  const int64_t queries = in.size(1), head_dim = in.size(2);
  torch::Tensor merged =
      at::empty({batch, queries, heads * head_dim}, in.options());
  const float* src = in.data_ptr<float>();
  float* dst = merged.data_ptr<float>();
  at::parallel_for(0, batch * queries, kRowsPerGrain / heads + 1,
                   [&](int64_t begin, int64_t end) {
                     for (int64_t row = begin; row < end; ++row) {
                       const int64_t b = row / queries, t = row % queries;
                       for (int64_t h = 0; h < heads; ++h) {
                         std::memcpy(
                             dst + (row * heads + h) * head_dim,
                             src + ((b * heads + h) * queries + t) * head_dim,
                             head_dim * sizeof(float));
                       }
                     }
                   });
  return merged;
}

}  // namespace gcvla

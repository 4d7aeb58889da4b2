#include "models/nn/onednn_attention.h"

#include <unordered_map>
#include <utility>

#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

using Tag = dnnl::memory::format_tag;
using Type = dnnl::memory::data_type;

}  // namespace

struct OneDnnAttention::Primitives {
  dnnl::memory::desc q, k_t, bias, scores, probabilities, v, out;
  dnnl::matmul scores_product, value_product;
  dnnl::softmax_v2_forward softmax;
  dnnl::memory::desc scratchpad;  // the largest of the three's
  std::string implementation;
};

OneDnnAttention::OneDnnAttention(const Options& options)
    : primitives_(options.max_primitives) {}

absl::StatusOr<std::unique_ptr<OneDnnAttention>> OneDnnAttention::Create(
    const Options& options) {
  if (options.max_primitives < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("OneDnnAttention: max_primitives must be at least 1, got ",
                     options.max_primitives));
  }
  return std::unique_ptr<OneDnnAttention>(new OneDnnAttention(options));
}

OneDnnAttention& OneDnnAttention::Shared() {
  static OneDnnAttention* const shared = new OneDnnAttention(Options{});
  return *shared;
}

OneDnnAttention::~OneDnnAttention() = default;

bool OneDnnAttention::Takes(const torch::Tensor& q, const torch::Tensor& k,
                            const torch::Tensor& v, const torch::Tensor& bias) {
  const at::ScalarType type = q.scalar_type();
  if (type != at::kFloat && type != at::kBFloat16) return false;
  for (const torch::Tensor* t : {&q, &k, &v}) {
    if (t->scalar_type() != type || !t->device().is_cpu() ||
        t->layout() != at::kStrided || t->dim() != 3 || !t->is_contiguous() ||
        t->numel() == 0) {
      return false;
    }
  }
  const int64_t n = q.size(0), head_dim = q.size(2), keys = k.size(1);
  if (k.size(0) != n || v.size(0) != n || k.size(2) != head_dim ||
      v.size(1) != keys || v.size(2) != head_dim) {
    return false;
  }
  if (!bias.defined()) return true;
  return bias.scalar_type() == at::kFloat && bias.device().is_cpu() &&
         bias.layout() == at::kStrided && bias.is_contiguous() &&
         bias.numel() == keys && bias.size(-1) == keys;
}

std::shared_ptr<OneDnnAttention::Primitives> OneDnnAttention::Make(
    const Key& key) {
  auto made = std::make_shared<Primitives>();
  const Type operands = key.bf16 ? Type::bf16 : Type::f32;
  const int64_t n = key.n, t = key.queries, s = key.keys, d = key.head_dim;
  made->q = dnnl::memory::desc({n, t, d}, operands, Tag::abc);
  // k is (n, S, Dh) row-major: read as (n, Dh, S), k^T, through strides.
  made->k_t = dnnl::memory::desc({n, d, s}, operands, Tag::acb);
  // One row of key bias for all n pairs: brgemm's matmul broadcasts a bias
  // over the batch and the queries, and has no kernel for one per pair
  // (oneDNN 2.6 falls back to its reference matmul, 20 times slower).
  if (key.bias) made->bias = dnnl::memory::desc({1, 1, s}, Type::f32, Tag::abc);
  made->scores = dnnl::memory::desc({n, t, s}, Type::f32, Tag::abc);
  made->probabilities = dnnl::memory::desc({n, t, s}, operands, Tag::abc);
  made->v = dnnl::memory::desc({n, s, d}, operands, Tag::abc);
  made->out = dnnl::memory::desc({n, t, d}, Type::f32, Tag::abc);

  dnnl::primitive_attr attr;
  attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
  const dnnl::engine& engine = OneDnnCpuEngine();
  const dnnl::matmul::primitive_desc scores(
      dnnl::matmul::desc(made->q, made->k_t, made->bias, made->scores), attr,
      engine);
  const dnnl::softmax_v2_forward::primitive_desc softmax(
      dnnl::softmax_v2_forward::desc(
          dnnl::prop_kind::forward_inference, dnnl::algorithm::softmax_accurate,
          made->scores, made->probabilities, /*softmax_axis=*/2),
      attr, engine);
  const dnnl::matmul::primitive_desc values(
      dnnl::matmul::desc(made->probabilities, made->v, made->out), attr,
      engine);
  made->scores_product = dnnl::matmul(scores);
  made->softmax = dnnl::softmax_v2_forward(softmax);
  made->value_product = dnnl::matmul(values);
  made->scratchpad = scores.scratchpad_desc();
  for (const dnnl::memory::desc& pad :
       {softmax.scratchpad_desc(), values.scratchpad_desc()}) {
    if (pad.get_size() > made->scratchpad.get_size()) made->scratchpad = pad;
  }
  made->implementation =
      absl::StrCat(scores.impl_info_str(), " ", softmax.impl_info_str(), " ",
                   values.impl_info_str());
  return made;
}

void OneDnnAttention::Attend(const torch::Tensor& q, const torch::Tensor& k,
                             const torch::Tensor& v, const torch::Tensor& bias,
                             torch::Tensor& out) {
  TORCH_CHECK(Takes(q, k, v, bias), "OneDnnAttention::Attend: q ", q.sizes(),
              " ", q.scalar_type(), ", k ", k.sizes(), ", v ", v.sizes(),
              " are not contiguous CPU (n, T, Dh), (n, S, Dh) operands of one "
              "type with a contiguous fp32 bias of S");
  const int64_t n = q.size(0), queries = q.size(1), keys = k.size(1),
                head_dim = q.size(2);
  TORCH_CHECK(out.scalar_type() == at::kFloat && out.is_contiguous() &&
                  out.sizes() == q.sizes(),
              "OneDnnAttention::Attend: out must be contiguous fp32 of q's "
              "shape ",
              q.sizes(), ", got ", out.sizes());
  const bool bf16 = q.scalar_type() == at::kBFloat16;
  const Key key{n, queries, keys, head_dim, bias.defined(), bf16};
  const std::shared_ptr<const Primitives> p =
      primitives_.Find(key, [&key] { return Make(key); });
  OneDnnUseTorchThreads();
  const dnnl::engine& engine = OneDnnCpuEngine();
  const dnnl::memory scratchpad(
      p->scratchpad, engine,
      OneDnnThreadScratchpad(static_cast<int64_t>(p->scratchpad.get_size())));
  torch::Tensor scores =
      at::empty({n, queries, keys}, q.options().dtype(at::kFloat));
  // fp32 probabilities overwrite the scores; bf16 ones need their own.
  torch::Tensor probabilities =
      bf16 ? at::empty({n, queries, keys}, q.options()) : scores;
  const dnnl::memory scores_memory(p->scores, engine, scores.data_ptr());
  const dnnl::memory probabilities_memory(p->probabilities, engine,
                                          probabilities.data_ptr());
  std::unordered_map<int, dnnl::memory> scores_args = {
      {DNNL_ARG_SRC, dnnl::memory(p->q, engine, q.data_ptr())},
      {DNNL_ARG_WEIGHTS, dnnl::memory(p->k_t, engine, k.data_ptr())},
      {DNNL_ARG_DST, scores_memory},
      {DNNL_ARG_SCRATCHPAD, scratchpad}};
  if (bias.defined()) {
    scores_args.emplace(DNNL_ARG_BIAS,
                        dnnl::memory(p->bias, engine, bias.data_ptr()));
  }
  OneDnnExecute(p->scores_product, scores_args);
  OneDnnExecute(p->softmax, {{DNNL_ARG_SRC, scores_memory},
                             {DNNL_ARG_DST, probabilities_memory},
                             {DNNL_ARG_SCRATCHPAD, scratchpad}});
  OneDnnExecute(p->value_product,
                {{DNNL_ARG_SRC, probabilities_memory},
                 {DNNL_ARG_WEIGHTS, dnnl::memory(p->v, engine, v.data_ptr())},
                 {DNNL_ARG_DST, dnnl::memory(p->out, engine, out.data_ptr())},
                 {DNNL_ARG_SCRATCHPAD, scratchpad}});
}

OneDnnAttention::Stats OneDnnAttention::stats() const {
  return primitives_.stats();
}

std::vector<std::string> OneDnnAttention::Implementations() const {
  std::vector<std::string> names;
  for (const auto& [key, primitives] : primitives_.Entries()) {
    names.push_back(primitives->implementation);
  }
  return names;
}

}  // namespace gcvla

#include "models/nn/onednn_matmul.h"

#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "dnnl.hpp"

namespace gcvla {
namespace {

using Tag = dnnl::memory::format_tag;
using Type = dnnl::memory::data_type;

// A recorded oneDNN Linear: the forward is OneDnnMatmul's own product (so a
// recorded pass gives the values an unrecorded one does, bit for bit), the
// backward torch's fp32 matmuls (the weights never require grad in
// serving). With a bf16 weight the rounding of x to bf16 passes the
// gradient through unchanged, the derivative of the product it rounds.
class RecordedLinear : public torch::autograd::Function<RecordedLinear> {
 public:
  static at::Tensor forward(torch::autograd::AutogradContext* ctx,
                            const at::Tensor& x, const at::Tensor& weight,
                            const at::Tensor& bias, OneDnnMatmul* matmul) {
    ctx->save_for_backward({x, weight});
    at::NoGradGuard no_grad;
    return matmul->Linear(x, weight, bias);
  }
  static torch::autograd::variable_list backward(
      torch::autograd::AutogradContext* ctx,
      torch::autograd::variable_list grads) {
    const torch::autograd::variable_list saved = ctx->get_saved_variables();
    const at::Tensor& x = saved[0];
    const at::Tensor& weight = saved[1];
    const at::Tensor rows = grads[0].reshape({-1, weight.size(0)});
    at::Tensor grad_x, grad_weight, grad_bias;
    if (ctx->needs_input_grad(0)) {
      grad_x = grads[0].matmul(weight.to(grads[0].scalar_type()));
    }
    if (ctx->needs_input_grad(1)) {
      grad_weight =
          rows.t().mm(x.reshape({-1, weight.size(1)})).to(weight.scalar_type());
    }
    if (ctx->needs_input_grad(2)) grad_bias = rows.sum(0);
    return {grad_x, grad_weight, grad_bias, at::Tensor()};
  }
};

bool RecordsGrad(const torch::Tensor& x, const torch::Tensor& weight,
                 const torch::Tensor& bias) {
  return at::GradMode::is_enabled() &&
         (x.requires_grad() || weight.requires_grad() ||
          (bias.defined() && bias.requires_grad()));
}

}  // namespace

struct OneDnnMatmul::Primitive {
  dnnl::memory::desc src, weights, bias, dst, scratchpad;
  dnnl::matmul matmul;
  std::string implementation;
};

OneDnnMatmul::OneDnnMatmul(const Options& options)
    : primitives_(options.max_primitives) {}
OneDnnMatmul::~OneDnnMatmul() = default;

absl::StatusOr<std::unique_ptr<OneDnnMatmul>> OneDnnMatmul::Create(
    const Options& options) {
  if (options.max_primitives < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("OneDnnMatmul: max_primitives must be at least 1, got ",
                     options.max_primitives));
  }
  return std::unique_ptr<OneDnnMatmul>(new OneDnnMatmul(options));
}

OneDnnMatmul& OneDnnMatmul::Shared() {
  static OneDnnMatmul* const shared = new OneDnnMatmul(Options{});
  return *shared;
}

bool OneDnnMatmul::Takes(const torch::Tensor& x, const torch::Tensor& weight,
                         const torch::Tensor& bias) {
  const auto cpu_of = [](const torch::Tensor& t, at::ScalarType type) {
    return t.scalar_type() == type && t.device().is_cpu() &&
           t.layout() == at::kStrided;
  };
  const auto fp32_cpu = [&](const torch::Tensor& t) {
    return cpu_of(t, at::kFloat);
  };
  const bool bf16 = cpu_of(weight, at::kBFloat16);
  if (!(fp32_cpu(x) || (bf16 && cpu_of(x, at::kBFloat16))) ||
      !(fp32_cpu(weight) || bf16) || x.dim() < 1 || weight.dim() != 2 ||
      !weight.is_contiguous()) {
    return false;
  }
  const int64_t n = weight.size(0), k = weight.size(1);
  if (n == 0 || k == 0 || x.size(-1) != k) return false;
  if (bias.defined() && (!fp32_cpu(bias) || bias.dim() != 1 ||
                         bias.size(0) != n || !bias.is_contiguous())) {
    return false;
  }
  return true;
}

bool OneDnnMatmul::RunsAvx512Here() {
  static const bool avx512 =
      dnnl::get_effective_cpu_isa() >= dnnl::cpu_isa::avx512_core;
  return avx512;
}

std::shared_ptr<OneDnnMatmul::Primitive> OneDnnMatmul::Make(const Key& key) {
  auto made = std::make_shared<Primitive>();
  const Type operands = key.bf16 ? Type::bf16 : Type::f32;
  made->src = dnnl::memory::desc({key.m, key.k}, operands, Tag::ab);
  made->weights = dnnl::memory::desc({key.k, key.n}, operands, Tag::ba);
  made->dst = dnnl::memory::desc({key.m, key.n},
                                 key.gelu ? Type::bf16 : Type::f32, Tag::ab);
  if (key.bias) made->bias = dnnl::memory::desc({1, key.n}, Type::f32, Tag::ab);
  dnnl::primitive_attr attr;
  attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
  if (key.gelu) {
    // On the fp32 accumulator (bias added), before the conversion to dst.
    dnnl::post_ops ops;
    ops.append_eltwise(1.0f, dnnl::algorithm::eltwise_gelu_erf, 0.0f, 0.0f);
    attr.set_post_ops(ops);
  }
  const dnnl::matmul::primitive_desc desc(
      dnnl::matmul::desc(made->src, made->weights, made->bias, made->dst), attr,
      OneDnnCpuEngine());
  made->scratchpad = desc.scratchpad_desc();
  made->implementation = desc.impl_info_str();
  made->matmul = dnnl::matmul(desc);
  return made;
}

torch::Tensor OneDnnMatmul::Linear(const torch::Tensor& x,
                                   const torch::Tensor& weight,
                                   const torch::Tensor& bias) {
  if (RecordsGrad(x, weight, bias)) {
    return RecordedLinear::apply(x, weight, bias, this);
  }
  return Run(x, weight, bias, /*gelu=*/false);
}

torch::Tensor OneDnnMatmul::LinearGelu(const torch::Tensor& x,
                                       const torch::Tensor& weight,
                                       const torch::Tensor& bias) {
  TORCH_CHECK(weight.scalar_type() == at::kBFloat16,
              "OneDnnMatmul::LinearGelu needs a bf16 weight");
  TORCH_CHECK(!RecordsGrad(x, weight, bias),
              "OneDnnMatmul::LinearGelu is not recorded by autograd");
  return Run(x, weight, bias, /*gelu=*/true);
}

torch::Tensor OneDnnMatmul::Run(const torch::Tensor& x,
                                const torch::Tensor& weight,
                                const torch::Tensor& bias, bool gelu) {
  const int64_t k = weight.size(1), n = weight.size(0);
  std::vector<int64_t> y_shape = x.sizes().vec();
  y_shape.back() = n;
  const bool bf16 = weight.scalar_type() == at::kBFloat16;
  const torch::Tensor rows =
      bf16 ? x.to(at::kBFloat16).contiguous() : x.contiguous();
  const int64_t m = k == 0 ? 0 : rows.numel() / k;
  torch::Tensor y =
      at::empty(y_shape, x.options().dtype(gelu ? at::kBFloat16 : at::kFloat));
  if (m == 0) return y;
  const Key key{m, k, n, bias.defined(), bf16, gelu};
  const std::shared_ptr<const Primitive> p =
      primitives_.Find(key, [&key] { return Make(key); });
  OneDnnUseTorchThreads();
  const dnnl::engine& engine = OneDnnCpuEngine();
  std::unordered_map<int, dnnl::memory> args = {
      {DNNL_ARG_SRC, dnnl::memory(p->src, engine, rows.data_ptr())},
      {DNNL_ARG_WEIGHTS, dnnl::memory(p->weights, engine, weight.data_ptr())},
      {DNNL_ARG_DST, dnnl::memory(p->dst, engine, y.data_ptr())},
      {DNNL_ARG_SCRATCHPAD,
       dnnl::memory(p->scratchpad, engine,
                    OneDnnThreadScratchpad(
                        static_cast<int64_t>(p->scratchpad.get_size())))}};
  if (bias.defined()) {
    args.emplace(DNNL_ARG_BIAS, dnnl::memory(p->bias, engine, bias.data_ptr()));
  }
  OneDnnExecute(p->matmul, args);
  return y;
}

OneDnnMatmul::Stats OneDnnMatmul::stats() const { return primitives_.stats(); }

std::vector<OneDnnMatmul::CachedShape> OneDnnMatmul::Cached() const {
  std::vector<CachedShape> shapes;
  for (const auto& [key, primitive] : primitives_.Entries()) {
    shapes.push_back({key.m, key.k, key.n, key.bias, key.bf16, key.gelu,
                      primitive->implementation});
  }
  return shapes;
}

}  // namespace gcvla

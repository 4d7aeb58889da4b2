// OneDnnAttention (models/nn/onednn_attention.h) against softmax(q k^T +
// b) v computed in double, within a worst-case bound derived here, so the
// comparison cannot flake:
//   scores: each is a sum of Dh products and the bias in fp32, so it is
//     within E = gamma_{Dh+1} (|q| |k|^T + |b|) of the exact one (Higham
//     3.1; gamma_n = n u / (1 - n u), u = 2^-24); E_max is the largest E
//     of the row over the keys that may be attended.
//   softmax: scores off by at most E_max move each probability by a factor
//     within e^{+-2 E_max}; oneDNN's exp, its sum of S terms and the
//     division add at most gamma_S + 4u relative. With bf16 operands the
//     probabilities are then rounded to bf16: 2^-8 relative more (its unit
//     roundoff: 8 significant bits).
//   values: a sum of S products of those probabilities and v in fp32 (with
//     bf16 operands the products are exact), gamma_S relative more.
// So |out - exact| <= 2 (2 E_max + 2 gamma_S + 4u [+ 2^-8]) (p |v|), the
// leading 2 covering the second-order terms. With bf16 operands the exact
// value is that of q, k and v rounded to bf16.
// Also: masked keys (bias -inf) get no weight, the shapes attention uses
// run on oneDNN's brgemm kernels (not its 20x slower reference), bad
// operands are refused, and the recorded (autograd) path through
// AttentionImpl gives the unrecorded values and torch's gradient.
#include "models/nn/onednn_attention.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "models/nn/attention.h"
#include "models/nn/fp32_matmul.h"
#include "models/nn/linear.h"
#include "models/nn/onednn_matmul.h"
#include "torch/csrc/autograd/autograd.h"

namespace gcvla {
namespace {

constexpr double kU = 1.0 / (1 << 24);

double Gamma(int64_t n) { return n * kU / (1 - n * kU); }

// The exact value (double) and the bound above, for operands as given (fp32
// values; pass bf16-rounded ones for a bf16 run).
struct Reference {
  at::Tensor out, bound;
};

Reference Exact(const at::Tensor& q, const at::Tensor& k, const at::Tensor& v,
                const at::Tensor& bias, bool bf16) {
  const at::Tensor qd = q.to(at::kDouble), kd = k.to(at::kDouble),
                   vd = v.to(at::kDouble);
  at::Tensor scores = at::bmm(qd, kd.transpose(1, 2));
  at::Tensor magnitude = at::bmm(qd.abs(), kd.abs().transpose(1, 2));
  if (bias.defined()) {
    const at::Tensor b = bias.to(at::kDouble).view({1, 1, -1});
    scores = scores + b;
    // Masked keys (-inf) carry no weight: their error does not count.
    magnitude = (magnitude + b.abs()).masked_fill(b.isinf(), 0.0);
  }
  const at::Tensor p = at::softmax(scores, -1);
  const int64_t dh = q.size(2), s = k.size(1);
  const at::Tensor e_max =
      std::get<0>((Gamma(dh + 1) * magnitude).max(-1, /*keepdim=*/true));
  const double rest = 2 * Gamma(s) + 4 * kU + (bf16 ? 1.0 / 256 : 0.0);
  return {at::bmm(p, vd), 2 * (2 * e_max + rest) * at::bmm(p, vd.abs())};
}

int64_t OverBound(const at::Tensor& out, const Reference& ref) {
  return ((out.to(at::kDouble) - ref.out).abs() > ref.bound)
      .sum()
      .item<int64_t>();
}

bool Bf16Runs() { return OneDnnMatmul::RunsAvx512Here(); }

std::unique_ptr<OneDnnAttention> Fresh(int max_primitives = 512) {
  OneDnnAttention::Options options;
  options.max_primitives = max_primitives;
  return OneDnnAttention::Create(options).value();
}

at::Tensor Bf16Values(const at::Tensor& t) {
  return t.to(at::kBFloat16).to(at::kFloat);
}

class OneDnnAttentionTest : public testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
  c10::InferenceMode inference_mode_;
};

// (n, T, S, Dh) of the model's attentions: the VLM's self-attention of
// small (one pair per call), the action expert's over the prefix and
// itself, the reader's pool, and odd sizes.
const std::vector<std::vector<int64_t>> kShapes = {
    {1, 541, 541, 32}, {4, 10, 541, 32}, {64, 10, 10, 32},
    {4, 16, 300, 32},  {3, 7, 5, 16},    {2, 1, 1, 8}};

TEST_F(OneDnnAttentionTest, MatchesTheExactValueWithinTheBound) {
  for (bool bf16 : {false, true}) {
    if (bf16 && !Bf16Runs()) continue;
    auto attention = Fresh();
    for (const auto& s : kShapes) {
      const at::Tensor q = at::randn({s[0], s[1], s[3]}) / std::sqrt(s[3]);
      const at::Tensor k = at::randn({s[0], s[2], s[3]});
      const at::Tensor v = at::randn({s[0], s[2], s[3]});
      at::Tensor bias = at::randn({s[2]});
      if (s[2] > 2) bias.narrow(0, s[2] - 2, 2).fill_(-INFINITY);
      for (const at::Tensor& b : {bias, at::Tensor()}) {
        const at::ScalarType type = bf16 ? at::kBFloat16 : at::kFloat;
        at::Tensor out = at::empty({s[0], s[1], s[3]});
        attention->Attend(q.to(type), k.to(type), v.to(type), b, out);
        const Reference ref =
            bf16 ? Exact(Bf16Values(q), Bf16Values(k), Bf16Values(v), b, true)
                 : Exact(q, k, v, b, false);
        EXPECT_EQ(OverBound(out, ref), 0)
            << (bf16 ? "bf16 " : "fp32 ") << s[0] << "x" << s[1] << "x" << s[2]
            << "x" << s[3] << " bias " << b.defined();
        EXPECT_TRUE(out.isfinite().all().item<bool>());
      }
    }
  }
}

// Masked keys are as good as absent: the same queries over the unmasked
// keys alone, within the bound, even where the masked keys' values are
// huge.
TEST_F(OneDnnAttentionTest, MaskedKeysCarryNoWeight) {
  auto attention = Fresh();
  const int64_t n = 4, t = 10, s = 50, kept = 30, dh = 32;
  const at::Tensor q = at::randn({n, t, dh}) / std::sqrt(dh);
  const at::Tensor k = at::randn({n, s, dh});
  at::Tensor v = at::randn({n, s, dh});
  v.narrow(1, kept, s - kept).fill_(1e30);
  at::Tensor bias = at::zeros({s});
  bias.narrow(0, kept, s - kept).fill_(-INFINITY);
  at::Tensor out = at::empty({n, t, dh});
  attention->Attend(q, k, v, bias, out);
  const at::Tensor kk = k.narrow(1, 0, kept).contiguous();
  const at::Tensor vk = v.narrow(1, 0, kept).contiguous();
  EXPECT_EQ(OverBound(out, Exact(q, kk, vk, at::Tensor(), false)), 0);
}

// The shapes above must not fall back to oneDNN's reference matmul (it
// did for a bias per pair: 20x slower), nor its reference softmax.
TEST_F(OneDnnAttentionTest, RunsOnJitKernelsWhereOneDnnRunsAvx512) {
  if (!OneDnnMatmul::RunsAvx512Here()) GTEST_SKIP() << "no AVX-512 oneDNN";
  auto attention = Fresh();
  for (bool bf16 : {false, true}) {
    const at::ScalarType type = bf16 ? at::kBFloat16 : at::kFloat;
    for (const auto& s : kShapes) {
      at::Tensor out = at::empty({s[0], s[1], s[3]});
      attention->Attend(at::randn({s[0], s[1], s[3]}).to(type),
                        at::randn({s[0], s[2], s[3]}).to(type),
                        at::randn({s[0], s[2], s[3]}).to(type),
                        at::zeros({1, 1, s[2]}), out);
    }
  }
  const std::vector<std::string> kernels = attention->Implementations();
  EXPECT_EQ(kernels.size(), 2 * kShapes.size());
  for (const std::string& kernel : kernels) {
    EXPECT_FALSE(absl::StrContains(kernel, "ref")) << kernel;
  }
}

TEST_F(OneDnnAttentionTest, CachesOnePrimitiveSetPerShape) {
  auto attention = Fresh(/*max_primitives=*/2);
  const auto run = [&](int64_t t) {
    at::Tensor out = at::empty({2, t, 8});
    attention->Attend(at::randn({2, t, 8}), at::randn({2, 5, 8}),
                      at::randn({2, 5, 8}), at::Tensor(), out);
  };
  run(3);
  run(3);
  run(4);
  EXPECT_EQ(attention->stats().primitives_created, 2);
  EXPECT_EQ(attention->stats().cache_hits, 1);
  run(5);  // a full cache is cleared first
  EXPECT_EQ(attention->stats().cached, 1);
  EXPECT_EQ(OneDnnAttention::Create({0}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// One instance serves every model worker: calls from several threads at
// once (the cache shared, the scratchpads per thread) give each the values
// a lone call gives, bit for bit (the same kernel on the same shape).
TEST_F(OneDnnAttentionTest, ConcurrentCallsGiveALoneCallsValues) {
  auto attention = Fresh();
  const at::Tensor q = at::randn({4, 10, 32}), k = at::randn({4, 300, 32}),
                   v = at::randn({4, 300, 32}), bias = at::zeros({300});
  at::Tensor alone = at::empty({4, 10, 32});
  attention->Attend(q, k, v, bias, alone);
  std::vector<int> mismatches(4, 0);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      c10::InferenceMode inference_mode;
      for (int i = 0; i < 20; ++i) {
        at::Tensor out = at::empty({4, 10, 32});
        attention->Attend(q, k, v, bias, out);
        mismatches[t] += !at::equal(out, alone);
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  EXPECT_EQ(mismatches, std::vector<int>(4, 0));
  EXPECT_EQ(attention->stats().primitives_created, 1);
}

TEST_F(OneDnnAttentionTest, RefusesOperandsItCannotTake) {
  const at::Tensor q = at::randn({2, 3, 8}), k = at::randn({2, 5, 8});
  const at::Tensor bias = at::zeros({5});
  EXPECT_TRUE(OneDnnAttention::Takes(q, k, k, bias));
  EXPECT_TRUE(OneDnnAttention::Takes(q, k, k, at::Tensor()));
  EXPECT_FALSE(OneDnnAttention::Takes(q.to(at::kDouble), k, k, bias));
  EXPECT_FALSE(OneDnnAttention::Takes(q, k.to(at::kBFloat16), k, bias));
  EXPECT_FALSE(OneDnnAttention::Takes(q.transpose(1, 2), k, k, bias));
  EXPECT_FALSE(OneDnnAttention::Takes(q, at::randn({2, 5, 4}), k, bias));
  EXPECT_FALSE(OneDnnAttention::Takes(q, k, at::randn({3, 5, 8}), bias));
  EXPECT_FALSE(OneDnnAttention::Takes(q, k, k, at::zeros({2, 1, 5})));
  EXPECT_FALSE(OneDnnAttention::Takes(q, k, k, at::zeros({4})));
  EXPECT_FALSE(OneDnnAttention::Takes(q, k, k, at::zeros({5}, at::kDouble)));
  EXPECT_FALSE(OneDnnAttention::Takes(
      at::randn({0, 3, 8}), at::randn({0, 5, 8}), at::randn({0, 5, 8}), bias));
  auto attention = Fresh();
  at::Tensor out = at::empty({2, 3, 8});
  EXPECT_THROW(attention->Attend(q, k, k, at::zeros({4}), out), c10::Error);
  at::Tensor wrong = at::empty({2, 3, 4});
  EXPECT_THROW(attention->Attend(q, k, k, bias, wrong), c10::Error);
}

// The guided flow steps run attention under autograd. Where attention runs
// on oneDNN, the recorded forward is OneDnnAttention's own (the unrecorded
// values, bit for bit) and the backward is the fp32 derivative: x's
// gradient within 1e-4 of torch's own kernels recorded (--fp32_matmul
// openblas), a tolerance far above fp32 noise and far below a wrong term.
TEST(OneDnnAttentionRecordedTest, GivesTheUnrecordedValuesAndTorchsGradient) {
  if (!Fp32AttentionOnOneDnn()) GTEST_SKIP() << "attention not on oneDNN";
  at::manual_seed(0);
  Attention attention(32, 32, 4);
  const at::Tensor x0 = at::randn({2, 9, 32});
  const at::Tensor mask = at::ones({2, 9}, at::kBool);
  mask[1].narrow(0, 6, 3).fill_(false);
  const at::Tensor key_bias = KeyBias(mask);
  const auto run = [&](bool recorded) {
    at::Tensor x = x0.clone().requires_grad_(recorded);
    at::Tensor y = attention->SelfAttend(x, key_bias);
    if (!recorded) return std::make_pair(y, at::Tensor());
    at::manual_seed(1);
    const at::Tensor w = at::randn(y.sizes());
    return std::make_pair(y.detach(),
                          torch::autograd::grad({(y * w).sum()}, {x})[0]);
  };
  at::Tensor unrecorded;
  {
    at::NoGradGuard no_grad;
    unrecorded = run(false).first;
  }
  const auto [onednn_y, onednn_grad] = run(true);
  EXPECT_TRUE(at::equal(onednn_y, unrecorded));
  const Fp32Matmul before = Fp32MatmulChosen();
  SetFp32Matmul(Fp32Matmul::kOpenBlas);
  const auto [torch_y, torch_grad] = run(true);
  SetFp32Matmul(before);
  EXPECT_LT((onednn_y - torch_y).abs().max().item<double>(), 1e-5);
  EXPECT_LT((onednn_grad - torch_grad).abs().max().item<double>(),
            1e-4 * torch_grad.abs().max().item<double>());
  EXPECT_GT(torch_grad.abs().max().item<double>(), 0.0);
}

}  // namespace
}  // namespace gcvla

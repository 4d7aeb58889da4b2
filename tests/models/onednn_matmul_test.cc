// OneDnnMatmul (models/nn/onednn_matmul.h) and the fp32 dispatch of
// ApplyLinear (models/nn/fp32_matmul.h): oneDNN's product against
// at::linear within the fp32 bound below, 3-D, strided and empty inputs,
// the primitive cache, the operands it refuses, the kAuto rule, its
// threads, and its bf16 product (bf16 weights) beside the fp32 one.
//
// The bound: each of at::linear and oneDNN sums K products and a bias in
// fp32, in some order, with or without FMA; each result then differs from
// the exact y by at most gamma_{K+1} (|x| |W|^T + |b|) per element
// (Higham, Accuracy and Stability of Numerical Algorithms, 3.1), with
// gamma_n = n u / (1 - n u) and u = 2^-24. So the two differ by at most
// twice that: a worst case, not a tail, so it cannot flake. A bf16 product
// is held to the same bound against at::linear of its operands rounded to
// bf16 and widened: a product of two bf16 values (8 significant bits each)
// is exact in fp32, so both again sum the same K exact products in fp32.
#include "models/nn/onednn_matmul.h"

#include <gtest/gtest.h>
#include <omp.h>

#include <cstdlib>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "dnnl.hpp"
#include "models/nn/fp32_matmul.h"
#include "models/nn/linear.h"
#include "torch/csrc/autograd/autograd.h"

namespace gcvla {
namespace {

// Elementwise 2 gamma_{K+1} (|x| |W|^T + |b|), in double.
at::Tensor Fp32PairBound(const at::Tensor& x, const at::Tensor& w,
                         const at::Tensor& b) {
  const double u = 1.0 / (1 << 24);
  const double n = static_cast<double>(w.size(1) + 1);
  const double gamma = n * u / (1 - n * u);
  at::Tensor magnitude =
      at::matmul(x.abs().to(at::kDouble), w.abs().to(at::kDouble).t());
  if (b.defined()) magnitude = magnitude + b.abs().to(at::kDouble);
  return 2 * gamma * magnitude;
}

// Count of elements of |y - at::linear| over the bound (0 expected).
int64_t OverBound(const at::Tensor& y, const at::Tensor& x, const at::Tensor& w,
                  const at::Tensor& b) {
  const at::Tensor diff =
      (y.to(at::kDouble) - at::linear(x, w, b).to(at::kDouble)).abs();
  return (diff > Fp32PairBound(x, w, b)).sum().item<int64_t>();
}

// Whether oneDNN's bf16 product is expected here: AVX-512, unless ctest's
// @onednn_avx2 rerun caps oneDNN below it (GCVLA_EXPECT_FP32_MATMUL, as
// for the kAuto rule below).
bool Bf16ExpectedOnOneDnn() {
  const char* expect = std::getenv("GCVLA_EXPECT_FP32_MATMUL");
  return expect != nullptr
             ? ParseFp32Matmul(expect).value() == Fp32Matmul::kOneDnn
             : __builtin_cpu_supports("avx512f");
}

// x rounded to bf16 and widened: the operand a bf16 product multiplies.
at::Tensor Bf16Operand(const at::Tensor& t) {
  return t.to(at::kBFloat16).to(at::kFloat);
}

std::unique_ptr<OneDnnMatmul> Fresh(int max_primitives = 512) {
  OneDnnMatmul::Options options;
  options.max_primitives = max_primitives;
  return OneDnnMatmul::Create(options).value();
}

class OneDnnMatmulTest : public testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
  c10::InferenceMode inference_mode_;
};

TEST_F(OneDnnMatmulTest, MatchesAtLinearWithinTheFp32BoundAtModelShapes) {
  auto matmul = Fresh();
  // K from 1 to the base MLP's 2048; the bound grows with K.
  const std::vector<std::vector<int64_t>> shapes = {
      {1, 1, 1},       {3, 7, 5},       {380, 64, 192},
      {10, 384, 1536}, {33, 2048, 512}, {1, 64, 64}};
  for (const auto& s : shapes) {
    const at::Tensor x = at::randn({s[0], s[1]});
    const at::Tensor w = at::randn({s[2], s[1]});
    const at::Tensor b = at::randn({s[2]});
    for (const at::Tensor& bias : {b, at::Tensor()}) {
      const at::Tensor y = matmul->Linear(x, w, bias);
      ASSERT_EQ(y.sizes(), (std::vector<int64_t>{s[0], s[2]}));
      EXPECT_EQ(OverBound(y, x, w, bias), 0)
          << s[0] << "x" << s[1] << "x" << s[2] << " bias " << bias.defined();
    }
  }
}

TEST_F(OneDnnMatmulTest, Bf16WeightsRoundXAndSumInFp32WithinTheBound) {
  ASSERT_EQ(OneDnnMatmul::RunsAvx512Here(), Bf16ExpectedOnOneDnn());
  if (!OneDnnMatmul::RunsAvx512Here()) return;  // ApplyLinearFollowsTheChoice
  auto matmul = Fresh();
  const std::vector<std::vector<int64_t>> shapes = {
      {1, 1, 1}, {3, 7, 5}, {380, 64, 192}, {10, 384, 1536}, {33, 2048, 512}};
  for (const auto& s : shapes) {
    const at::Tensor x = at::randn({s[0], s[1]});
    const at::Tensor w = at::randn({s[2], s[1]}).to(at::kBFloat16);
    const at::Tensor b = at::randn({s[2]});
    for (const at::Tensor& bias : {b, at::Tensor()}) {
      const at::Tensor y = matmul->Linear(x, w, bias);
      ASSERT_EQ(y.scalar_type(), at::kFloat);
      ASSERT_EQ(y.sizes(), (std::vector<int64_t>{s[0], s[2]}));
      EXPECT_EQ(OverBound(y, Bf16Operand(x), w.to(at::kFloat), bias), 0)
          << s[0] << "x" << s[1] << "x" << s[2] << " bias " << bias.defined();
    }
  }
  // One primitive per type: the fp32 product of the same shape is another.
  const at::Tensor x = at::randn({4, 16});
  const at::Tensor w = at::randn({8, 16});
  const int64_t made = matmul->stats().primitives_created;
  matmul->Linear(x, w, at::Tensor());
  matmul->Linear(x, w.to(at::kBFloat16), at::Tensor());
  EXPECT_EQ(matmul->stats().primitives_created, made + 2);
  int bf16_shapes = 0;
  for (const OneDnnMatmul::CachedShape& shape : matmul->Cached()) {
    bf16_shapes += shape.bf16;
  }
  EXPECT_EQ(bf16_shapes, 2 * 5 + 1);
}

// LinearGelu against at::gelu of Linear's own product rounded to bf16: the
// two products may sum in another order (within the fp32 bound, times
// GELU's slope, at most 1.13), and GELU's last fp32 bits (oneDNN's erf
// against libm's) may move a rounding to the next bf16 value, one bf16
// unit, at most 2^-7 of the value. A worst case again.
TEST_F(OneDnnMatmulTest, LinearGeluIsGeluOfTheProductRoundedToBf16) {
  if (!OneDnnMatmul::RunsAvx512Here()) return;  // checked by the test above
  auto matmul = Fresh();
  const std::vector<std::vector<int64_t>> shapes = {
      {1, 64, 64}, {380, 64, 256}, {10, 384, 1536}, {33, 512, 2048}};
  for (const auto& s : shapes) {
    const at::Tensor x = at::randn({s[0], s[1]});
    const at::Tensor w = (at::randn({s[2], s[1]}) / 8).to(at::kBFloat16);
    const at::Tensor b = at::randn({s[2]});
    const at::Tensor y = matmul->LinearGelu(x, w, b);
    ASSERT_EQ(y.scalar_type(), at::kBFloat16);
    ASSERT_EQ(y.sizes(), (std::vector<int64_t>{s[0], s[2]}));
    const at::Tensor ref =
        at::gelu(matmul->Linear(x, w, b)).to(at::kBFloat16).to(at::kDouble);
    const at::Tensor got = y.to(at::kDouble);
    const at::Tensor bound =
        at::maximum(got.abs(), ref.abs()) / 128 +
        1.13 * Fp32PairBound(Bf16Operand(x), w.to(at::kFloat), b);
    EXPECT_EQ(((got - ref).abs() > bound).sum().item<int64_t>(), 0)
        << s[0] << "x" << s[1] << "x" << s[2];
  }
  bool cached_gelu = false;
  for (const OneDnnMatmul::CachedShape& shape : matmul->Cached()) {
    cached_gelu |= shape.gelu;
  }
  EXPECT_TRUE(cached_gelu);
  // Only for a bf16 weight, and never under autograd.
  EXPECT_THROW(matmul->LinearGelu(at::randn({2, 8}), at::randn({4, 8}), {}),
               c10::Error);
  c10::InferenceMode off(false);
  EXPECT_THROW(
      matmul->LinearGelu(at::randn({2, 8}).requires_grad_(),
                         at::randn({4, 8}).to(at::kBFloat16), at::Tensor()),
      c10::Error);
}

// An MLP's first layer: fused into bf16 where both layers are bf16 and
// nothing is recorded; otherwise GELU of ApplyLinear in fp32.
TEST_F(OneDnnMatmulTest, ApplyLinearGeluFusesOnlyBetweenBf16Layers) {
  const at::Tensor x = at::randn({6, 32});
  const at::Tensor w = at::randn({48, 32}) / 4;
  const at::Tensor b = at::randn({48});
  const at::Tensor next = at::randn({8, 48});
  const at::Tensor fp32 = ApplyLinearGelu(x, w, b, next);
  EXPECT_EQ(fp32.scalar_type(), at::kFloat);
  EXPECT_TRUE(at::equal(fp32, at::gelu(ApplyLinear(x, w, b))));
  // bf16 below (when this machine runs bf16 at all: not under @onednn_avx2).
  if (!CheckBf16LinearRuns(torch::kCPU).ok()) return;
  const at::Tensor w16 = w.to(at::kBFloat16);
  EXPECT_EQ(ApplyLinearGelu(x, w16, b, next).scalar_type(), at::kFloat);
  if (OneDnnMatmul::RunsAvx512Here()) {
    const at::Tensor fused = ApplyLinearGelu(x, w16, b, next.to(at::kBFloat16));
    EXPECT_EQ(fused.scalar_type(), at::kBFloat16);
    EXPECT_TRUE(at::equal(fused, OneDnnMatmul::Shared().LinearGelu(x, w16, b)));
  }
  c10::InferenceMode off(false);  // tensors made from here on may record
  const at::Tensor recorded =
      ApplyLinearGelu(at::randn({6, 32}).requires_grad_(),
                      (at::randn({48, 32}) / 4).to(at::kBFloat16),
                      at::randn({48}), at::randn({8, 48}).to(at::kBFloat16));
  EXPECT_EQ(recorded.scalar_type(), at::kFloat);
  EXPECT_TRUE(recorded.requires_grad());
}

TEST_F(OneDnnMatmulTest, ThreeDimensionalAndNonContiguousInputs) {
  auto matmul = Fresh();
  const at::Tensor w = at::randn({48, 32});
  const at::Tensor b = at::randn({48});
  const at::Tensor x3 = at::randn({4, 9, 32});
  const at::Tensor transposed = at::randn({9, 4, 32}).transpose(0, 1);
  const at::Tensor sliced = at::randn({4, 9, 64}).slice(2, 0, 64, 2);
  for (const at::Tensor& x : {x3, transposed, sliced}) {
    ASSERT_TRUE(OneDnnMatmul::Takes(x, w, b));
    const at::Tensor y = matmul->Linear(x, w, b);
    ASSERT_EQ(y.sizes(), (std::vector<int64_t>{4, 9, 48}));
    EXPECT_EQ(OverBound(y.reshape({-1, 48}), x.reshape({-1, 32}), w, b), 0);
  }
}

TEST_F(OneDnnMatmulTest, EmptyBatchGivesAnEmptyResultAndNoPrimitive) {
  auto matmul = Fresh();
  const at::Tensor w = at::randn({8, 16});
  EXPECT_EQ(matmul->Linear(at::randn({0, 16}), w, at::randn({8})).sizes(),
            (std::vector<int64_t>{0, 8}));
  EXPECT_EQ(matmul->Linear(at::randn({2, 0, 16}), w, at::Tensor()).sizes(),
            (std::vector<int64_t>{2, 0, 8}));
  EXPECT_EQ(matmul->stats().primitives_created, 0);
}

TEST_F(OneDnnMatmulTest, CachesOnePrimitivePerShapeAndBias) {
  auto matmul = Fresh();
  const at::Tensor w = at::randn({24, 16});
  matmul->Linear(at::randn({5, 16}), w, at::randn({24}));
  matmul->Linear(at::randn({5, 16}), w, at::randn({24}));  // a hit
  OneDnnMatmul::Stats stats = matmul->stats();
  EXPECT_EQ(stats.primitives_created, 1);
  EXPECT_EQ(stats.cache_hits, 1);
  matmul->Linear(at::randn({5, 16}), w, at::Tensor());     // no bias: new
  matmul->Linear(at::randn({6, 16}), w, at::randn({24}));  // new M
  stats = matmul->stats();
  EXPECT_EQ(stats.primitives_created, 3);
  EXPECT_EQ(stats.cached, 3);
  ASSERT_EQ(matmul->Cached().size(), 3u);
  EXPECT_FALSE(matmul->Cached().front().implementation.empty());
}

TEST_F(OneDnnMatmulTest, AFullCacheIsClearedFirst) {
  auto matmul = Fresh(/*max_primitives=*/2);
  const at::Tensor w = at::randn({4, 4});
  for (int64_t m : {1, 2, 3})
    matmul->Linear(at::randn({m, 4}), w, at::Tensor());
  EXPECT_EQ(matmul->stats().primitives_created, 3);
  EXPECT_EQ(matmul->stats().cached, 1);
}

TEST_F(OneDnnMatmulTest, CreateRefusesNoPrimitivesQuotingTheValue) {
  OneDnnMatmul::Options options;
  options.max_primitives = 0;
  const auto made = OneDnnMatmul::Create(options);
  ASSERT_FALSE(made.ok());
  EXPECT_TRUE(absl::StrContains(made.status().message(), "max_primitives"));
  EXPECT_TRUE(absl::StrContains(made.status().message(), "got 0"));
}

TEST(OneDnnMatmulTakesTest, RefusesWhatItCannotRunAsIs) {
  const at::Tensor x = at::randn({3, 8});
  const at::Tensor w = at::randn({5, 8});
  EXPECT_TRUE(OneDnnMatmul::Takes(x, w, at::Tensor()));
  EXPECT_TRUE(OneDnnMatmul::Takes(x, w.to(at::kBFloat16), at::randn({5})));
  // bf16 x (LinearGelu's result) only with a bf16 weight.
  EXPECT_TRUE(OneDnnMatmul::Takes(x.to(at::kBFloat16), w.to(at::kBFloat16),
                                  at::Tensor()));
  EXPECT_FALSE(OneDnnMatmul::Takes(x.to(at::kBFloat16), w, at::Tensor()));
  EXPECT_FALSE(OneDnnMatmul::Takes(x, w.to(at::kBFloat16),
                                   at::randn({5}).to(at::kBFloat16)));
  EXPECT_FALSE(OneDnnMatmul::Takes(x, w.to(at::kHalf), at::Tensor()));
  EXPECT_FALSE(OneDnnMatmul::Takes(x.to(at::kDouble), w, at::Tensor()));
  EXPECT_FALSE(OneDnnMatmul::Takes(x, at::randn({8, 5}).t(), at::Tensor()));
  EXPECT_FALSE(OneDnnMatmul::Takes(x, at::randn({5, 7}), at::Tensor()));
  EXPECT_FALSE(OneDnnMatmul::Takes(x, w, at::randn({4})));
  EXPECT_FALSE(OneDnnMatmul::Takes(x, at::randn({5, 0}), at::Tensor()));
}

// A recorded product of x0 (x: a leaf copy that requires grad), checked to
// be the unrecorded product bit for bit.
struct RecordedPass {
  at::Tensor x, y;
};
RecordedPass RecordedEqualsUnrecorded(OneDnnMatmul& matmul,
                                      const at::Tensor& x0, const at::Tensor& w,
                                      const at::Tensor& b) {
  at::Tensor unrecorded;
  {
    at::NoGradGuard no_grad;
    unrecorded = matmul.Linear(x0, w, b);
  }
  const at::Tensor x = x0.clone().requires_grad_();
  const at::Tensor y = matmul.Linear(x, w, b);
  EXPECT_TRUE(y.requires_grad());
  EXPECT_TRUE(at::equal(y.detach(), unrecorded));
  return {x, y};
}

// Recorded (the guided RTC path): the forward is the unrecorded product bit
// for bit (the same kernel and shape; docs/MODELS.md "What runs under
// autograd"), and the gradients are torch's within the fp32 bound.
TEST(OneDnnMatmulGradTest, RecordedForwardIsTheUnrecordedOneAndGradsMatch) {
  auto matmul = Fresh();
  const at::Tensor w = at::randn({12, 40});
  const at::Tensor b = at::randn({12});
  const at::Tensor x0 = at::randn({3, 5, 40});
  const auto [x, y] = RecordedEqualsUnrecorded(*matmul, x0, w, b);
  const at::Tensor e = at::randn_like(y);
  const at::Tensor grad = torch::autograd::grad({y}, {x}, {e})[0];
  const at::Tensor x_ref = x0.clone().requires_grad_();
  const at::Tensor grad_ref =
      torch::autograd::grad({at::linear(x_ref, w, b)}, {x_ref}, {e})[0];
  // A weight that requires grad gets one too (serving never asks for it).
  const at::Tensor wg = w.clone().requires_grad_();
  const at::Tensor grad_w =
      torch::autograd::grad({matmul->Linear(x0, wg, b)}, {wg}, {e})[0];
  const at::Tensor wg_ref = w.clone().requires_grad_();
  const at::Tensor grad_w_ref =
      torch::autograd::grad({at::linear(x0, wg_ref, b)}, {wg_ref}, {e})[0];
  // grad_x = e W sums N = 12 products, grad_w = e^T x sums M = 15: each
  // pair within 2 gamma_n of its magnitudes, as above.
  at::NoGradGuard no_grad;
  const auto gamma = [](double n) {
    return n / (1 << 24) / (1 - n / (1 << 24));
  };
  const at::Tensor e_rows = e.reshape({-1, 12}).abs();
  const at::Tensor bound_x = 2 * gamma(12) * at::matmul(e.abs(), w.abs());
  const at::Tensor bound_w =
      2 * gamma(15) * e_rows.t().mm(x0.reshape({-1, 40}).abs());
  EXPECT_EQ(((grad - grad_ref).abs() > bound_x).sum().item<int64_t>(), 0);
  EXPECT_EQ(((grad_w - grad_w_ref).abs() > bound_w).sum().item<int64_t>(), 0);
}

// The same with a bf16 weight: the recorded forward is the unrecorded one,
// and grad_x = e W of the widened weight (the rounding of x to bf16 passes
// the gradient through), within the fp32 bound.
TEST(OneDnnMatmulGradTest, RecordedBf16ForwardIsTheUnrecordedOne) {
  if (!OneDnnMatmul::RunsAvx512Here()) return;  // checked by the test above
  auto matmul = Fresh();
  const at::Tensor w = at::randn({12, 40}).to(at::kBFloat16);
  const at::Tensor b = at::randn({12});
  const at::Tensor x0 = at::randn({3, 5, 40});
  const auto [x, y] = RecordedEqualsUnrecorded(*matmul, x0, w, b);
  const at::Tensor e = at::randn_like(y);
  const at::Tensor grad = torch::autograd::grad({y}, {x}, {e})[0];
  at::NoGradGuard no_grad;
  const at::Tensor wide = w.to(at::kFloat);
  const double gamma = 12.0 / (1 << 24) / (1 - 12.0 / (1 << 24));
  const at::Tensor bound = 2 * gamma * at::matmul(e.abs(), wide.abs());
  EXPECT_EQ(((grad - at::matmul(e, wide)).abs() > bound).sum().item<int64_t>(),
            0);
}

TEST(Fp32MatmulTest, ParsesEachNameAndQuotesABadOne) {
  for (Fp32Matmul k :
       {Fp32Matmul::kAuto, Fp32Matmul::kOpenBlas, Fp32Matmul::kOneDnn}) {
    EXPECT_EQ(ParseFp32Matmul(Fp32MatmulName(k)).value(), k);
  }
  const auto bad = ParseFp32Matmul("mkl");
  ASSERT_FALSE(bad.ok());
  EXPECT_TRUE(absl::StrContains(bad.status().message(), "'mkl'"));
  EXPECT_TRUE(absl::StrContains(bad.status().message(), "fp32_matmul"));
}

// The kAuto rule: oneDNN where it runs AVX-512 (every measured product
// above 2^15 multiply-adds won there), for products above 2^15 only;
// OpenBLAS otherwise. ctest's @onednn_avx2 rerun caps oneDNN below AVX-512
// with ONEDNN_MAX_CPU_ISA and expects OpenBLAS everywhere.
TEST(Fp32MatmulTest, AutoPicksOneDnnForLargeProductsWhereItRunsAvx512) {
  const char* expect = std::getenv("GCVLA_EXPECT_FP32_MATMUL");
  const bool avx512 =
      expect != nullptr ? ParseFp32Matmul(expect).value() == Fp32Matmul::kOneDnn
                        : __builtin_cpu_supports("avx512f");
  SetFp32Matmul(Fp32Matmul::kAuto);
  EXPECT_EQ(Fp32LinearOnOneDnn(32, 32, 33), avx512);  // 33792 > 2^15
  EXPECT_EQ(Fp32LinearOnOneDnn(1, 14, 512), false);   // 7168
  EXPECT_EQ(Fp32LinearOnOneDnn(8, 64, 64), false);    // 32768 = 2^15
  EXPECT_EQ(Fp32LinearOnOneDnn(950, 512, 2048), avx512);
  EXPECT_TRUE(absl::StrContains(DescribeFp32Matmul(),
                                avx512 ? "onednn above 32768" : "openblas"));
  SetFp32Matmul(Fp32Matmul::kOpenBlas);
  EXPECT_FALSE(Fp32LinearOnOneDnn(950, 512, 2048));
  EXPECT_EQ(DescribeFp32Matmul(), "openblas");
  SetFp32Matmul(Fp32Matmul::kOneDnn);
  EXPECT_TRUE(Fp32LinearOnOneDnn(1, 1, 1));
  EXPECT_EQ(DescribeFp32Matmul(), "onednn");
  SetFp32Matmul(Fp32Matmul::kAuto);
}

TEST(Fp32MatmulTest, ApplyLinearFollowsTheChoice) {
  c10::InferenceMode inference_mode;
  const at::Tensor x = at::randn({7, 40});
  const at::Tensor w = at::randn({12, 40});
  const at::Tensor b = at::randn({12});
  SetFp32Matmul(Fp32Matmul::kOpenBlas);
  const int64_t before = OneDnnMatmul::Shared().stats().primitives_created +
                         OneDnnMatmul::Shared().stats().cache_hits;
  // The same kernel as at::linear in the same process: the same bits.
  EXPECT_TRUE(at::equal(ApplyLinear(x, w, b), at::linear(x, w, b)));
  EXPECT_EQ(OneDnnMatmul::Shared().stats().primitives_created +
                OneDnnMatmul::Shared().stats().cache_hits,
            before);
  SetFp32Matmul(Fp32Matmul::kOneDnn);
  EXPECT_EQ(OverBound(ApplyLinear(x, w, b), x, w, b), 0);
  EXPECT_EQ(OneDnnMatmul::Shared().stats().primitives_created +
                OneDnnMatmul::Shared().stats().cache_hits,
            before + 1);
  // bf16 weights, whatever --fp32_matmul says: oneDNN's bf16 product where
  // it runs (the same bits as the shared instance's), libtorch's bf16 path
  // elsewhere (when this machine runs bf16 at all), beside the fp32
  // primitive in one process.
  const at::Tensor w16 = w.to(at::kBFloat16);
  for (Fp32Matmul kernel : {Fp32Matmul::kOpenBlas, Fp32Matmul::kOneDnn}) {
    SetFp32Matmul(kernel);
    if (!CheckBf16LinearRuns(torch::kCPU).ok()) continue;
    const OneDnnMatmul::Stats was = OneDnnMatmul::Shared().stats();
    const at::Tensor y = ApplyLinear(x, w16, b);
    const OneDnnMatmul::Stats now = OneDnnMatmul::Shared().stats();
    EXPECT_EQ(y.scalar_type(), at::kFloat);
    EXPECT_EQ(now.primitives_created + now.cache_hits,
              was.primitives_created + was.cache_hits +
                  (OneDnnMatmul::RunsAvx512Here() ? 1 : 0));
    if (OneDnnMatmul::RunsAvx512Here()) {
      EXPECT_TRUE(at::equal(y, OneDnnMatmul::Shared().Linear(x, w16, b)));
      EXPECT_EQ(OverBound(y, Bf16Operand(x), w16.to(at::kFloat), b), 0);
    } else {
      EXPECT_LT((y - at::linear(x, w, b)).abs().max().item<double>(),
                0.1 * at::linear(x, w, b).abs().max().item<double>());
    }
    EXPECT_EQ(OverBound(ApplyLinear(x, w, b), x, w, b), 0);
  }
  SetFp32Matmul(Fp32Matmul::kAuto);
}

// oneDNN (Debian's build runs OpenMP) threads as the calling thread's
// OpenMP setting says; a worker thread the server starts must get
// libtorch's intra-op count, not OpenMP's default of one per core.
TEST(OneDnnMatmulThreadsTest, AFreshThreadRunsWithLibtorchsThreadCount) {
  at::set_num_threads(1);
  int after = 0;
  std::thread([&] {
    c10::InferenceMode inference_mode;
    OneDnnMatmul::Shared().Linear(at::randn({16, 16}), at::randn({16, 16}),
                                  at::Tensor());
    after = omp_get_max_threads();
  }).join();
  EXPECT_EQ(after, 1);
}

TEST(OneDnnMatmulThreadsTest, ConcurrentCallsOnOneShapeEachGetTheirProduct) {
  auto matmul = Fresh();
  const at::Tensor w = at::randn({64, 96});
  const at::Tensor b = at::randn({64});
  std::vector<at::Tensor> xs, ys(4);
  for (int i = 0; i < 4; ++i) xs.push_back(at::randn({50, 96}));
  std::vector<std::thread> threads;
  for (int i = 0; i < 4; ++i) {
    threads.emplace_back([&, i] {
      c10::InferenceMode inference_mode;
      for (int r = 0; r < 20; ++r) ys[i] = matmul->Linear(xs[i], w, b);
    });
  }
  for (std::thread& t : threads) t.join();
  c10::InferenceMode inference_mode;
  for (int i = 0; i < 4; ++i) EXPECT_EQ(OverBound(ys[i], xs[i], w, b), 0);
}

}  // namespace
}  // namespace gcvla

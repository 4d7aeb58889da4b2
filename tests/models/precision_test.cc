// --precision bf16 (SetMatmulPrecision, TorchPolicyModel::Options
// .precision) on the tiny package: which parameters are held in bf16, fp32
// left untouched, the bf16 answers within the derived bound of the fp32
// ones (tests/models/bf16_bound.h), a row alone and in a batch of 16 within
// it, and a bf16 package (ExportWeights of a bf16 model) serving exactly as
// the fp32 package does in bf16.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "models/gcvla_policy.h"
#include "models/model_weights.h"
#include "models/nn/linear.h"
#include "models/policy_batch.h"
#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"
#include "tests/models/bf16_bound.h"
#include "tests/models/policy_test_util.h"

namespace gcvla {
namespace {

using testing_util::Bf16Bound;
using testing_util::MaxAbsDiff;
using testing_util::TinyConfig;
using testing_util::TinyPackageDir;
using testing_util::VelocityBf16Stages;
using testing_util::VlmBf16Stages;

std::unique_ptr<TorchPolicyModel> Load(const std::string& dir,
                                       Precision precision) {
  TorchPolicyModel::Options options;
  options.precision = precision;
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      TorchPolicyModel::Load(dir, options);
  EXPECT_TRUE(model.ok()) << model.status();
  return model.ok() ? *std::move(model) : nullptr;
}

// A varied row: scene, seed and every per-row option cycle with `i`.
ActInput VariedInput(int i) {
  ActInput in = SyntheticActInput(TinyConfig(), i);
  in.options.seed = 2000 + i;
  in.options.gcrf_mode = GcrfMode(i % 3);
  in.options.placement = ResidualPlacement((i / 3) % 3);
  in.options.reader_mode = ReaderMode(i % 4);
  if (i % 5 == 1) {
    in.view_present[1] = false;
    in.images[1].clear();
  }
  return in;
}

std::vector<ActResult> ActAll(TorchPolicyModel& model,
                              const std::vector<ActInput>& rows) {
  std::vector<ActResult> out;
  for (absl::StatusOr<ActResult>& r : model.Act(rows)) {
    EXPECT_TRUE(r.ok()) << r.status();
    out.push_back(r.ok() ? *std::move(r) : ActResult());
  }
  return out;
}

// max over the physical dims of |chunk - mean - std x_0|: the part of the
// chunk the flow computed (x_0 itself carries no rounding).
double ChunkScale(const ActResult& fp32, const ActInput& in) {
  const ModelConfig& c = TinyConfig();
  const torch::Tensor noise = BuildPolicyBatch(c, {in}).noise[0];
  double scale = 0;
  for (int t = 0; t < c.action_horizon; ++t) {
    for (int dim : c.physical_dims) {
      const double x0 = noise[t][dim].item<float>();
      const double v = fp32.action_chunk[t * c.action_dim + dim];
      scale = std::max(
          scale, std::abs(v - c.action_mean[dim] - c.action_std[dim] * x0));
    }
  }
  return scale;
}

double MaxAbsValue(const std::vector<float>& v) {
  double m = 0;
  for (float x : v) m = std::max(m, double(std::abs(x)));
  return m;
}

// `bf16` against `fp32` (a row's answers), each quantity within its bound.
void ExpectWithinBf16Bound(const ActResult& fp32, const ActResult& bf16,
                           const ActInput& in) {
  const ModelConfig& c = TinyConfig();
  const int vlm = VlmBf16Stages(c);
  const int velocity = VelocityBf16Stages(c);
  EXPECT_LE(MaxAbsDiff(bf16.action_chunk, fp32.action_chunk),
            Bf16Bound(velocity, ChunkScale(fp32, in), true));
  EXPECT_LE(MaxAbsDiff(bf16.next_history.h_flow, fp32.next_history.h_flow),
            Bf16Bound(velocity, MaxAbsValue(fp32.next_history.h_flow), true));
  EXPECT_LE(MaxAbsDiff(bf16.gc_confidence, fp32.gc_confidence),
            Bf16Bound(vlm, 1.0, false));
  EXPECT_LE(MaxAbsDiff(bf16.gc_magnitude, fp32.gc_magnitude),
            Bf16Bound(vlm, MaxAbsValue(fp32.gc_magnitude), false));
  EXPECT_LE(std::abs(bf16.router_probability - fp32.router_probability),
            Bf16Bound(velocity, 1.0, false));
  EXPECT_LE(std::abs(bf16.q_mu - fp32.q_mu), Bf16Bound(velocity, 1.0, false));
  EXPECT_LE(std::abs(bf16.q_zero - fp32.q_zero),
            Bf16Bound(velocity, 1.0, false));
}

TEST(PrecisionTest, Bf16HoldsTheMatmulWeightsOfVlmReaderAndExpert) {
  std::unique_ptr<TorchPolicyModel> model =
      Load(TinyPackageDir(), Precision::kBf16);
  ASSERT_NE(model, nullptr);
  EXPECT_EQ(model->precision(), Precision::kBf16);
  int bf16_weights = 0;
  for (const auto& item : model->policy()->named_modules()) {
    auto* linear = item.value()->as<LinearImpl>();
    if (linear == nullptr) continue;
    const std::string& name = item.key();
    const bool served_bf16 = absl::StartsWith(name, "vlm.") ||
                             absl::StartsWith(name, "reader.") ||
                             absl::StartsWith(name, "action_expert.");
    SCOPED_TRACE(name);
    EXPECT_EQ(linear->weight.scalar_type(),
              served_bf16 ? torch::kBFloat16 : torch::kFloat32);
    EXPECT_EQ(linear->bias.scalar_type(), torch::kFloat32);
    bf16_weights += served_bf16;
  }
  EXPECT_GT(bf16_weights, 20);
  // Every other parameter (LayerNorm, embeddings, the patch convolution,
  // the GC head, the GCRF) stays fp32.
  int64_t bf16_values = 0;
  for (const auto& item : model->policy()->named_parameters()) {
    if (item.value().scalar_type() == torch::kBFloat16) {
      bf16_values += item.value().numel();
      EXPECT_TRUE(absl::EndsWith(item.key(), ".weight")) << item.key();
    }
  }
  EXPECT_GT(bf16_values, TinyConfig().ParameterCount() / 2);
}

TEST(PrecisionTest, Fp32IsTheDefaultAndHoldsEveryParameterInFp32) {
  std::unique_ptr<TorchPolicyModel> model = Load(TinyPackageDir(), {});
  ASSERT_NE(model, nullptr);
  EXPECT_EQ(model->precision(), Precision::kFp32);
  for (const auto& item : model->policy()->named_parameters()) {
    EXPECT_EQ(item.value().scalar_type(), torch::kFloat32) << item.key();
  }
}

TEST(PrecisionTest, Bf16IsWithinTheBoundOfFp32AndBatchInvariant) {
  std::unique_ptr<TorchPolicyModel> fp32 =
      Load(TinyPackageDir(), Precision::kFp32);
  std::unique_ptr<TorchPolicyModel> bf16 =
      Load(TinyPackageDir(), Precision::kBf16);
  ASSERT_NE(fp32, nullptr);
  ASSERT_NE(bf16, nullptr);
  std::vector<ActInput> rows;
  for (int i = 0; i < 16; ++i) rows.push_back(VariedInput(i));
  const std::vector<ActResult> reference = ActAll(*fp32, rows);
  const std::vector<ActResult> together = ActAll(*bf16, rows);
  double largest_chunk_error = 0;
  for (int i = 0; i < 16; ++i) {
    SCOPED_TRACE(i);
    const ActResult alone = ActAll(*bf16, {rows[i]})[0];
    ExpectWithinBf16Bound(reference[i], together[i], rows[i]);
    ExpectWithinBf16Bound(reference[i], alone, rows[i]);
    // A row alone and in the batch: within the bound of each other.
    ExpectWithinBf16Bound(alone, together[i], rows[i]);
    largest_chunk_error = std::max<double>(
        largest_chunk_error,
        MaxAbsDiff(together[i].action_chunk, reference[i].action_chunk));
  }
  // bf16 is really in use: the answers are not the fp32 ones.
  EXPECT_GT(largest_chunk_error, 1e-5);
  std::printf("largest |bf16 - fp32| of the chunk over 16 rows: %.3g\n",
              largest_chunk_error);
}

// Where libtorch cannot run a bf16 matmul (the ctest entry
// precision_test@onednn_avx2 caps oneDNN at AVX2, and sets
// GCVLA_EXPECT_BF16_REFUSED), the load refuses bf16 naming the way out;
// elsewhere bf16 loads and answers.
TEST(PrecisionTest, Bf16LoadsOrIsRefusedNamingFp32) {
  TorchPolicyModel::Options options;
  options.precision = Precision::kBf16;
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      TorchPolicyModel::Load(TinyPackageDir(), options);
  const char* expect_refused = std::getenv("GCVLA_EXPECT_BF16_REFUSED");
  if (expect_refused != nullptr && std::string(expect_refused) == "1") {
    ASSERT_FALSE(model.ok());
    EXPECT_EQ(model.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_THAT(model.status().message(),
                ::testing::HasSubstr("cannot run a bf16 matmul"));
    EXPECT_THAT(model.status().message(),
                ::testing::HasSubstr("serve in fp32"));
    return;
  }
  ASSERT_TRUE(model.ok()) << model.status();
  EXPECT_EQ(ActAll(**model, {VariedInput(0)}).size(), 1u);
}

TEST(PrecisionTest, Bf16PackageServesAsTheFp32PackageInBf16) {
  std::unique_ptr<TorchPolicyModel> bf16 =
      Load(TinyPackageDir(), Precision::kBf16);
  ASSERT_NE(bf16, nullptr);
  const std::vector<TensorToWrite> tensors = ExportWeights(*bf16->policy());
  int bf16_tensors = 0;
  for (const TensorToWrite& t : tensors) bf16_tensors += t.dtype == "BF16";
  EXPECT_GT(bf16_tensors, 20);
  const std::string dir = ::testing::TempDir() + "/gcvla_precision_bf16_" +
                          std::to_string(::getpid());
  ASSERT_TRUE(WriteModelPackage(dir, TinyConfig(), tensors).ok());
  std::unique_ptr<TorchPolicyModel> from_bf16 = Load(dir, Precision::kBf16);
  ASSERT_NE(from_bf16, nullptr);
  std::vector<ActInput> rows;
  for (int i = 0; i < 4; ++i) rows.push_back(VariedInput(i));
  const std::vector<ActResult> a = ActAll(*bf16, rows);
  const std::vector<ActResult> b = ActAll(*from_bf16, rows);
  for (int i = 0; i < 4; ++i) {
    // The same bf16 weights, fp32 biases and kernels in one process.
    EXPECT_EQ(a[i].action_chunk, b[i].action_chunk);
    EXPECT_EQ(a[i].gc_tokens, b[i].gc_tokens);
    EXPECT_EQ(a[i].q_mu, b[i].q_mu);
  }
  // The bf16 package loads in fp32 too (widened exactly).
  std::unique_ptr<TorchPolicyModel> widened = Load(dir, Precision::kFp32);
  ASSERT_NE(widened, nullptr);
  EXPECT_EQ(widened->precision(), Precision::kFp32);
}

}  // namespace
}  // namespace gcvla

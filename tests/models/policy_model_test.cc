// TorchPolicyModel::Act through the torch-free PolicyModel interface, on the
// tiny package.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"
#include "tests/models/policy_test_util.h"

namespace gcvla {
namespace {

using testing_util::MaxAbsDiff;
using testing_util::TinyConfig;
using testing_util::TinyPackageDir;

class PolicyModelTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    auto loaded = TorchPolicyModel::Load(TinyPackageDir(), {});
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    model_ = loaded->release();
  }
  static void TearDownTestSuite() { delete model_; }

  ActResult ActOne(const ActInput& in) {
    std::vector<absl::StatusOr<ActResult>> results = model_->Act({in});
    EXPECT_EQ(results.size(), 1u);
    EXPECT_TRUE(results[0].ok()) << results[0].status();
    return results[0].ok() ? *results[0] : ActResult();
  }

  static TorchPolicyModel* model_;
};
TorchPolicyModel* PolicyModelTest::model_ = nullptr;

// A varied row: scene, seed and every per-row option cycle with `i`.
ActInput VariedInput(int i) {
  ActInput in = SyntheticActInput(TinyConfig(), i);
  in.options.seed = 1000 + i;
  in.options.gcrf_mode = GcrfMode(i % 3);
  in.options.placement = ResidualPlacement((i / 3) % 3);
  in.options.reader_mode = ReaderMode(i % 4);
  if (i % 5 == 1) {  // a missing wrist view
    in.view_present[1] = false;
    in.images[1].clear();
  }
  if (i % 2 == 1) {  // mid-episode: a previous replan's flow history
    in.history.step = i;
    for (int j = 0; j < TinyConfig().gcrf_context_part_dim; ++j) {
      in.history.h_flow.push_back(0.1f * std::sin(float(i + j)));
    }
  }
  return in;
}

TEST_F(PolicyModelTest, SameSeedGivesIdenticalChunk) {
  ActInput in = SyntheticActInput(TinyConfig(), 3);
  in.options.seed = 42;
  const ActResult a = ActOne(in);
  const ActResult b = ActOne(in);
  ASSERT_EQ(a.action_chunk.size(), 10u * 32u);
  EXPECT_EQ(a.action_chunk, b.action_chunk);
  EXPECT_EQ(a.gc_tokens, b.gc_tokens);
  EXPECT_EQ(a.next_history.h_flow, b.next_history.h_flow);
}

TEST_F(PolicyModelTest, DifferentSeedsGiveDifferentChunks) {
  ActInput in = SyntheticActInput(TinyConfig(), 3);
  in.options.seed = 1;
  const ActResult a = ActOne(in);
  in.options.seed = 2;
  const ActResult b = ActOne(in);
  EXPECT_GT(MaxAbsDiff(a.action_chunk, b.action_chunk), 1e-3f);
  // The GC prediction depends on the observation only, not on x_0.
  EXPECT_EQ(a.gc_tokens, b.gc_tokens);
}

TEST_F(PolicyModelTest, BatchOfSixteenMatchesSingleRequests) {
  std::vector<ActInput> batch;
  for (int i = 0; i < 16; ++i) batch.push_back(VariedInput(i));
  std::vector<absl::StatusOr<ActResult>> batched = model_->Act(batch);
  ASSERT_EQ(batched.size(), 16u);
  for (int i = 0; i < 16; ++i) {
    SCOPED_TRACE(i);
    ASSERT_TRUE(batched[i].ok()) << batched[i].status();
    const ActResult alone = ActOne(batch[i]);
    const ActResult& together = *batched[i];
    EXPECT_LE(MaxAbsDiff(together.action_chunk, alone.action_chunk), 1e-4f);
    EXPECT_LE(MaxAbsDiff(together.gc_confidence, alone.gc_confidence), 1e-4f);
    EXPECT_LE(MaxAbsDiff(together.gc_magnitude, alone.gc_magnitude), 1e-4f);
    EXPECT_LE(
        MaxAbsDiff(together.next_history.h_flow, alone.next_history.h_flow),
        1e-4f);
    EXPECT_EQ(together.gc_tokens, alone.gc_tokens);
    EXPECT_EQ(together.gc_slot_valid, alone.gc_slot_valid);
    EXPECT_EQ(together.router_decision, alone.router_decision);
    EXPECT_EQ(together.intervened, alone.intervened);
    EXPECT_EQ(together.mu_selected, alone.mu_selected);
    EXPECT_NEAR(together.router_probability, alone.router_probability, 1e-4);
    EXPECT_NEAR(together.q_mu, alone.q_mu, 1e-4);
    EXPECT_NEAR(together.q_zero, alone.q_zero, 1e-4);
    EXPECT_NEAR(together.correction_inf_norm, alone.correction_inf_norm, 1e-4);
    EXPECT_EQ(together.next_history.step, batch[i].history.step + 1);
  }
}

TEST_F(PolicyModelTest, MissingViewSlotsAreReportedInvalid) {
  ActInput in = SyntheticActInput(TinyConfig(), 0);
  in.view_present[2] = false;
  in.images[2].clear();
  const ActResult r = ActOne(in);
  ASSERT_EQ(r.gc_slot_valid.size(), size_t(kGcSlots));
  for (int slot = 0; slot < kGcSlots; ++slot) {
    EXPECT_EQ(r.gc_slot_valid[slot], slot < 2 * kGcSlotsPerView) << slot;
  }
  EXPECT_EQ(r.gc_tokens.size(), size_t(kGcSlots));
  EXPECT_EQ(r.gc_magnitude.size(), size_t(kGcSlots));
}

TEST_F(PolicyModelTest, ActionIsZeroOnNonPhysicalDims) {
  const ModelConfig& c = TinyConfig();
  const ActResult r = ActOne(VariedInput(4));
  std::vector<bool> physical(c.action_dim, false);
  for (int d : c.physical_dims) physical[d] = true;
  float physical_norm = 0.f;
  for (int t = 0; t < c.action_horizon; ++t) {
    for (int d = 0; d < c.action_dim; ++d) {
      const float v = r.action_chunk[t * c.action_dim + d];
      if (physical[d]) {
        physical_norm += std::abs(v);
      } else {
        EXPECT_EQ(v, 0.f) << "row " << t << " dim " << d;
      }
    }
  }
  EXPECT_GT(physical_norm, 0.f);
}

TEST_F(PolicyModelTest, CorrectionNormIsBoundedByEpsilon) {
  for (int i = 0; i < 8; ++i) {
    const ActResult r = ActOne(VariedInput(i));
    EXPECT_LE(r.correction_inf_norm, TinyConfig().residual_scale_epsilon);
    EXPECT_GE(r.router_probability, 0.f);
    EXPECT_LE(r.router_probability, 1.f);
  }
}

TEST_F(PolicyModelTest, MalformedRowFailsAloneNamingTheField) {
  ActInput bad_state = SyntheticActInput(TinyConfig(), 0);
  bad_state.state.pop_back();
  ActInput good = SyntheticActInput(TinyConfig(), 1);
  good.options.seed = 5;
  std::vector<absl::StatusOr<ActResult>> results =
      model_->Act({good, bad_state, good});
  ASSERT_EQ(results.size(), 3u);
  EXPECT_EQ(results[1].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(results[1].status().message(),
              ::testing::HasSubstr("batch row 1"));
  EXPECT_THAT(results[1].status().message(), ::testing::HasSubstr("state"));
  // Its batch mates are computed, as they would be without it (the same
  // rows in a batch of the same shape: bitwise, docs/TESTING.md).
  ASSERT_TRUE(results[0].ok()) << results[0].status();
  ASSERT_TRUE(results[2].ok()) << results[2].status();
  std::vector<absl::StatusOr<ActResult>> alone = model_->Act({good, good});
  ASSERT_TRUE(alone[0].ok() && alone[1].ok());
  EXPECT_EQ(results[0]->action_chunk, alone[0]->action_chunk);
  EXPECT_EQ(results[2]->action_chunk, alone[1]->action_chunk);

  ActInput no_view = SyntheticActInput(TinyConfig(), 0);
  no_view.view_present = {false, false, false};
  EXPECT_THAT(model_->Act({no_view})[0].status().message(),
              ::testing::HasSubstr("no camera view"));

  ActInput short_image = SyntheticActInput(TinyConfig(), 0);
  short_image.images[0].resize(10);
  EXPECT_THAT(model_->Act({short_image})[0].status().message(),
              ::testing::HasSubstr("images[head] has 10 bytes"));
}

TEST_F(PolicyModelTest, EmptyBatchGivesNoResults) {
  EXPECT_TRUE(model_->Act({}).empty());
}

TEST_F(PolicyModelTest, FingerprintIsManifestHash) {
  EXPECT_THAT(model_->fingerprint(), ::testing::StartsWith("sha256:"));
  EXPECT_EQ(model_->fingerprint().size(), 7u + 64u);
}

}  // namespace
}  // namespace gcvla

// PolicyModel::Act through the torch-free interface, on the tiny package.
#include "models/policy_model.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "models/synthetic_observation.h"
#include "tests/models/policy_test_util.h"

namespace gcvla {
namespace {

using testing_util::MaxAbsDiff;
using testing_util::TinyConfig;
using testing_util::TinyPackageDir;

class PolicyModelTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    auto loaded = PolicyModel::Load(TinyPackageDir(), {});
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    model_ = loaded->release();
  }
  static void TearDownTestSuite() { delete model_; }

  ActResult ActOne(const ActInput& in) {
    auto results = model_->Act({in});
    EXPECT_TRUE(results.ok()) << results.status();
    return results.ok() ? (*results)[0] : ActResult();
  }

  static PolicyModel* model_;
};
PolicyModel* PolicyModelTest::model_ = nullptr;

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
  auto batched = model_->Act(batch);
  ASSERT_TRUE(batched.ok()) << batched.status();
  ASSERT_EQ(batched->size(), 16u);
  for (int i = 0; i < 16; ++i) {
    SCOPED_TRACE(i);
    const ActResult alone = ActOne(batch[i]);
    const ActResult& together = (*batched)[i];
    EXPECT_LE(MaxAbsDiff(together.action_chunk, alone.action_chunk), 1e-4f);
    EXPECT_LE(MaxAbsDiff(together.gc_confidence, alone.gc_confidence), 1e-4f);
    EXPECT_LE(MaxAbsDiff(together.gc_magnitude, alone.gc_magnitude), 1e-4f);
    EXPECT_LE(
        MaxAbsDiff(together.next_history.h_flow, alone.next_history.h_flow),
        1e-4f);
    EXPECT_EQ(together.gc_tokens, alone.gc_tokens);
    EXPECT_EQ(together.gc_slot_valid, alone.gc_slot_valid);
    EXPECT_EQ(together.router_decision, alone.router_decision);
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

TEST_F(PolicyModelTest, RejectsMalformedRowsNamingTheField) {
  ActInput bad_state = SyntheticActInput(TinyConfig(), 0);
  bad_state.state.pop_back();
  ActInput good = SyntheticActInput(TinyConfig(), 1);
  auto result = model_->Act({good, bad_state});
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(result.status().message(), ::testing::HasSubstr("batch row 1"));
  EXPECT_THAT(result.status().message(), ::testing::HasSubstr("state"));

  ActInput no_view = SyntheticActInput(TinyConfig(), 0);
  no_view.view_present = {false, false, false};
  EXPECT_THAT(model_->Act({no_view}).status().message(),
              ::testing::HasSubstr("no camera view"));

  ActInput short_image = SyntheticActInput(TinyConfig(), 0);
  short_image.images[0].resize(10);
  EXPECT_THAT(model_->Act({short_image}).status().message(),
              ::testing::HasSubstr("images[head] has 10 bytes"));
}

TEST_F(PolicyModelTest, EmptyBatchGivesNoResults) {
  auto result = model_->Act({});
  ASSERT_TRUE(result.ok());
  EXPECT_TRUE(result->empty());
}

TEST_F(PolicyModelTest, FingerprintIsManifestHash) {
  EXPECT_THAT(model_->fingerprint(), ::testing::StartsWith("sha256:"));
  EXPECT_EQ(model_->fingerprint().size(), 7u + 64u);
}

}  // namespace
}  // namespace gcvla

// Tests for EncodeActResponse: exactly the documented fields at each
// diagnostics level.
#include "server/response_encoder.h"

#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/request_decoder.h"
#include "tests/server/server_test_util.h"

namespace gcvla {
namespace {

using ::gcvla::testing_util::kFingerprint;
using ::gcvla::testing_util::TinyConfig;
using ::testing::ElementsAre;
using ::testing::ElementsAreArray;

// A result whose every value is distinct and traceable to its index.
ActResult MakeResult() {
  ActResult result;
  for (int i = 0; i < 10 * 32; ++i) result.action_chunk.push_back(0.01f * i);
  for (int s = 0; s < kGcSlots; ++s) {
    result.gc_tokens.push_back(s % 64);
    result.gc_confidence.push_back(0.5f + s / 1000.f);
    result.gc_slot_valid.push_back(s < 100 || s >= 200);  // head, wrist_right
    result.gc_magnitude.push_back(2.f * s);
  }
  result.router_probability = 0.75f;
  // GCRF forced on where the router alone would not have intervened.
  result.router_decision = false;
  result.intervened = true;
  result.q_mu = 1.5f;
  result.q_zero = -0.5f;
  result.mu_selected = true;
  result.correction_inf_norm = 0.125f;
  result.next_history = {5, std::vector<float>(32, 0.25f),
                         std::vector<float>(70, -0.5f)};
  result.rtc.applied = true;
  result.rtc.executed_steps = 4;
  result.rtc.delay_steps = 2;
  result.rtc.prefix_max_abs_error = 0.0625f;
  result.rtc.overlap_rms_error = 0.375f;
  result.rtc.guidance_weight_max = 7.5f;
  return result;
}

// Head and wrist_right present, wrist_left missing, as the decoder sets it.
DecodedRequest MakeRequest(v1::DiagnosticsLevel level) {
  DecodedRequest request;
  request.episode_id = "ep-9";
  request.step = 4;
  request.seed = 1234567890123ull;
  request.diagnostics = level;
  request.input.view_present = {true, false, true};
  request.input.options.gcrf_mode = GcrfMode::kForcedOn;
  request.input.options.placement = ResidualPlacement::kFirstStepImpulse;
  return request;
}

class ResponseEncoderTest : public ::testing::Test {
 protected:
  v1::ActResponse Encode(const ActResult& result, v1::DiagnosticsLevel level) {
    v1::ActResponse response;
    EncodeActResponse(result, MakeRequest(level), config_, kFingerprint, codec_,
                      &response);
    return response;
  }

  ModelConfig config_ = TinyConfig();
  EpisodeStateCodec codec_{kFingerprint, 32, EpisodeStateKeys(), 70};
};

TEST_F(ResponseEncoderTest, NoneLevelHasActionsStateAndSeedOnly) {
  const ActResult result = MakeResult();
  const v1::ActResponse response = Encode(result, v1::DIAGNOSTICS_LEVEL_NONE);
  EXPECT_EQ(response.episode_id(), "ep-9");
  EXPECT_EQ(response.step(), 4);
  EXPECT_EQ(response.seed(), 1234567890123ull);
  EXPECT_EQ(response.model_fingerprint(), kFingerprint);
  EXPECT_EQ(response.actions().horizon(), 10u);
  EXPECT_EQ(response.actions().action_dim(), 32u);
  EXPECT_THAT(response.actions().values(),
              ElementsAreArray(result.action_chunk));
  EXPECT_THAT(response.actions().physical_dims(),
              ElementsAre(0, 1, 2, 3, 4, 5, 6));
  EXPECT_THAT(response.actions().dim_names(),
              ElementsAre("dx", "dy", "dz", "drx", "dry", "drz", "gripper"));
  EXPECT_FALSE(response.has_gc());
  EXPECT_FALSE(response.has_gcrf());
  EXPECT_FALSE(response.has_rtc());
  EXPECT_FALSE(response.has_timing());
  absl::StatusOr<FlowHistory> next =
      codec_.Decode(response.next_state().blob(), "ep-9");
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(next->step, 5);
  EXPECT_EQ(next->h_flow, std::vector<float>(32, 0.25f));
  EXPECT_EQ(next->previous_chunk, std::vector<float>(70, -0.5f));
}

TEST_F(ResponseEncoderTest, SummaryLevelAddsGcrfAndGcValidity) {
  const ActResult result = MakeResult();
  const v1::ActResponse response =
      Encode(result, v1::DIAGNOSTICS_LEVEL_SUMMARY);
  ASSERT_EQ(response.gc().slot_valid_size(), 300);
  EXPECT_TRUE(response.gc().slot_valid(99));
  EXPECT_FALSE(response.gc().slot_valid(100));
  EXPECT_FALSE(response.gc().slot_valid(199));
  EXPECT_TRUE(response.gc().slot_valid(200));
  EXPECT_EQ(response.gc().valid_slots(), 200u);
  EXPECT_THAT(response.gc().confidence(),
              ElementsAreArray(result.gc_confidence));
  EXPECT_EQ(response.gc().tokens_size(), 0);
  EXPECT_EQ(response.gc().magnitude_maps_size(), 0);
  const v1::GcrfDiagnostics& gcrf = response.gcrf();
  EXPECT_FLOAT_EQ(gcrf.router_probability(), 0.75f);
  EXPECT_FALSE(gcrf.router_decision());
  EXPECT_TRUE(gcrf.intervened());
  EXPECT_FLOAT_EQ(gcrf.q_mu(), 1.5f);
  EXPECT_FLOAT_EQ(gcrf.q_zero(), -0.5f);
  EXPECT_TRUE(gcrf.mu_selected());
  EXPECT_FLOAT_EQ(gcrf.correction_inf_norm(), 0.125f);
  EXPECT_EQ(gcrf.placement(), v1::RESIDUAL_PLACEMENT_FIRST_STEP_IMPULSE);
  EXPECT_EQ(gcrf.mode(), v1::GCRF_MODE_FORCED_ON);
  const v1::RtcDiagnostics& rtc = response.rtc();
  EXPECT_TRUE(rtc.applied());
  EXPECT_EQ(rtc.executed_steps(), 4u);
  EXPECT_EQ(rtc.delay_steps(), 2u);
  EXPECT_EQ(rtc.prefix_max_abs_error(), 0.0625f);
  EXPECT_EQ(rtc.overlap_rms_error(), 0.375f);
  EXPECT_EQ(rtc.guidance_weight_max(), 7.5f);
}

TEST_F(ResponseEncoderTest, FullLevelAddsTokensAndMapsForPresentViews) {
  const ActResult result = MakeResult();
  const v1::ActResponse response = Encode(result, v1::DIAGNOSTICS_LEVEL_FULL);
  EXPECT_EQ(response.gc().slot_valid_size(), 300);
  EXPECT_EQ(response.gc().confidence_size(), 300);
  ASSERT_EQ(response.gc().tokens_size(), 300);
  EXPECT_EQ(response.gc().tokens(0), 0u);
  EXPECT_EQ(response.gc().tokens(299), 299u % 64);
  // wrist_left is missing: no map for it.
  ASSERT_EQ(response.gc().magnitude_maps_size(), 2);
  const v1::ViewMagnitudeMap& head = response.gc().magnitude_maps(0);
  const v1::ViewMagnitudeMap& wrist_right = response.gc().magnitude_maps(1);
  EXPECT_EQ(head.slot(), v1::CAMERA_SLOT_HEAD);
  EXPECT_EQ(wrist_right.slot(), v1::CAMERA_SLOT_WRIST_RIGHT);
  ASSERT_EQ(head.values_size(), 100);
  ASSERT_EQ(wrist_right.values_size(), 100);
  EXPECT_FLOAT_EQ(head.values(0), 0.f);
  EXPECT_FLOAT_EQ(head.values(99), 198.f);
  EXPECT_FLOAT_EQ(wrist_right.values(0), 400.f);
  EXPECT_FLOAT_EQ(wrist_right.values(99), 598.f);
  EXPECT_TRUE(response.has_gcrf());
}

TEST_F(ResponseEncoderTest, FullLevelWithoutCodebookHasNoMaps) {
  ActResult result = MakeResult();
  result.gc_magnitude.clear();
  const v1::ActResponse response = Encode(result, v1::DIAGNOSTICS_LEVEL_FULL);
  EXPECT_EQ(response.gc().tokens_size(), 300);
  EXPECT_EQ(response.gc().magnitude_maps_size(), 0);
}

TEST_F(ResponseEncoderTest, KeepsTimingAndReplacesEverythingElse) {
  v1::ActResponse response;
  response.mutable_timing()->set_preprocess_us(321);
  response.set_episode_id("stale");
  response.mutable_gc()->add_tokens(7);
  EncodeActResponse(MakeResult(), MakeRequest(v1::DIAGNOSTICS_LEVEL_NONE),
                    config_, kFingerprint, codec_, &response);
  EXPECT_EQ(response.timing().preprocess_us(), 321);
  EXPECT_EQ(response.episode_id(), "ep-9");
  EXPECT_FALSE(response.has_gc());
}

}  // namespace
}  // namespace gcvla

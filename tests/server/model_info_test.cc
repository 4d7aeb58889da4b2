// Tests for MakeModelInfo against the shipped tiny config.
#include "server/model_info.h"

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/server_test_util.h"

namespace gcvla {
namespace {

using ::gcvla::testing_util::kFingerprint;
using ::gcvla::testing_util::TinyConfig;
using ::gcvla::testing_util::TinyConfigJson;
using ::testing::ElementsAre;

TEST(MakeModelInfoTest, ReportsTinyConfigAndLimits) {
  RequestLimits limits;
  limits.max_instruction_bytes = 512;
  const std::string json = TinyConfigJson();
  const v1::ModelInfo info =
      MakeModelInfo(TinyConfig(), kFingerprint, json, limits);
  EXPECT_EQ(info.config_name(), "tiny");
  EXPECT_EQ(info.fingerprint(), kFingerprint);
  EXPECT_EQ(info.config_json(), json);
  EXPECT_EQ(info.image_size(), 32u);
  EXPECT_EQ(info.resize_policy(), "letterbox");
  EXPECT_THAT(info.camera_slots(),
              ElementsAre(v1::CAMERA_SLOT_HEAD, v1::CAMERA_SLOT_WRIST_LEFT,
                          v1::CAMERA_SLOT_WRIST_RIGHT));
  EXPECT_EQ(info.state_dim(), 8u);
  EXPECT_EQ(info.max_instruction_bytes(), 512u);
  EXPECT_EQ(info.action_horizon(), 10u);
  EXPECT_EQ(info.action_dim(), 32u);
  EXPECT_THAT(info.physical_dims(), ElementsAre(0, 1, 2, 3, 4, 5, 6));
  EXPECT_THAT(info.dim_names(),
              ElementsAre("dx", "dy", "dz", "drx", "dry", "drz", "gripper"));
  EXPECT_EQ(info.flow_steps(), 10u);
  EXPECT_FLOAT_EQ(info.residual_scale_epsilon(), 0.2f);
  EXPECT_FLOAT_EQ(info.selection_margin(), 0.0f);
  EXPECT_FLOAT_EQ(info.router_threshold(), 0.5f);
}

TEST(MakeModelInfoTest, ReportsStretchPolicy) {
  ModelConfig config = TinyConfig();
  config.resize_policy = ResizePolicy::kStretch;
  EXPECT_EQ(MakeModelInfo(config, kFingerprint, "{}", RequestLimits())
                .resize_policy(),
            "stretch");
}

}  // namespace
}  // namespace gcvla

// MujocoWorld and GantryArm (sim/mujoco) on the shipped scenes: names are
// checked, the servos hold and move the gripper, a snapshot and a rerun
// replay bitwise (the same computation in one process), and the renderer
// gives the three cameras' images with depth and segmentation.

#include "sim/mujoco/mujoco_world.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <vector>

#include "sim/mujoco/gantry_arm.h"

namespace gcvla::sim {
namespace {

using ::testing::HasSubstr;

std::unique_ptr<MujocoWorld> Tabletop() {
  auto world = MujocoWorld::Create({GCVLA_MUJOCO_SCENE_DIR "/tabletop.xml"});
  EXPECT_TRUE(world.ok()) << world.status();
  return world.ok() ? *std::move(world) : nullptr;
}

// The red cube at (x, y) resting on the table, the gripper open above.
GantryArm Place(MujocoWorld& world, double x, double y) {
  auto arm = GantryArm::Create(&world, {});
  EXPECT_TRUE(arm.ok()) << arm.status();
  EXPECT_TRUE(
      world.SetJointPosition("cube_red", {x, y, 0.0199, 1, 0, 0, 0}).ok());
  EXPECT_TRUE(
      world.SetJointPosition("cube_blue", {-0.2, -0.2, 0.0199, 1, 0, 0, 0})
          .ok());
  EXPECT_TRUE(arm->Reset({{x, y, 0.15}, 0.0, true}).ok());
  world.Forward();
  return *std::move(arm);
}

TEST(MujocoWorldTest, RefusesAMissingFileNamingIt) {
  auto world = MujocoWorld::Create({"/nonexistent/scene.xml"});
  ASSERT_FALSE(world.ok());
  EXPECT_EQ(world.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(world.status().message(), HasSubstr("/nonexistent/scene.xml"));
}

TEST(MujocoWorldTest, UnknownNamesAndBadArgumentsAreRefused) {
  auto world = Tabletop();
  ASSERT_NE(world, nullptr);
  EXPECT_EQ(world->BodyPose("cube_green").status().message(),
            "body cube_green: not in the model");
  EXPECT_EQ(world->SetControl("elbow", 0).code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(world->SetJointPosition("cube_red", {0, 0, 0}).message(),
            "joint cube_red: 3 position entries, expected 7");
  EXPECT_EQ(world->Step(0).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(world->SetMocapPose("cube_red", {}).message(),
            "body cube_red is not a mocap body");
  auto too_big = world->Render({"head", 300, 2});
  EXPECT_THAT(too_big.status().message(), HasSubstr("must be in [1, 448]"));
  auto arm = GantryArm::Create(world.get(), {});
  ASSERT_TRUE(arm.ok());
  EXPECT_EQ(arm->Act({0, 0, 0}).message(),
            "action has 3 entries, expected 7 [dx dy dz drx dry drz gripper]");
  EXPECT_EQ(arm->Act({0, 0, NAN, 0, 0, 0, 0}).message(),
            "action[2] = nan is not finite");
}

TEST(GantryArmTest, HoldsItsPoseAgainstGravityAndTracksDeltas) {
  auto world = Tabletop();
  ASSERT_NE(world, nullptr);
  GantryArm arm = Place(*world, 0.1, 0.1);
  for (int i = 0; i < 20; ++i)
    ASSERT_TRUE(arm.Act({0, 0, 0, 0, 0, 0, -1}).ok());
  auto q = arm.RobotState();
  ASSERT_TRUE(q.ok());
  EXPECT_NEAR((*q)[2], 0.15, 1e-4);  // 1 s: the z servo's bias carries it
  EXPECT_NEAR((*q)[6], 0.04, 1e-4);  // open
  // 10 ticks of +2 cm in x, +0.1 rad of yaw: 20 cm and 1 rad.
  for (int i = 0; i < 10; ++i) {
    ASSERT_TRUE(arm.Act({0.02, 0, 0, 0, 0, 0.1, -1}).ok());
  }
  for (int i = 0; i < 5; ++i) ASSERT_TRUE(arm.Act({0, 0, 0, 0, 0, 0, -1}).ok());
  q = arm.RobotState();
  ASSERT_TRUE(q.ok());
  EXPECT_NEAR((*q)[0], 0.28, 1e-3);  // 0.3 clipped to the workspace
  EXPECT_NEAR((*q)[5], 1.0, 1e-2);
  // Deltas beyond the per-tick limit are clipped: 1 m asked, 4 cm done.
  ASSERT_TRUE(arm.Act({-1.0, 0, 0, 0, 0, 0, -1}).ok());
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(arm.Act({0, 0, 0, 0, 0, 0, -1}).ok());
  q = arm.RobotState();
  EXPECT_NEAR((*q)[0], 0.24, 2e-3);
  // Shut on nothing, the fingers meet at 6 mm from the axis.
  for (int i = 0; i < 5; ++i) ASSERT_TRUE(arm.Act({0, 0, 0, 0, 0, 0, 1}).ok());
  q = arm.RobotState();
  EXPECT_NEAR((*q)[6], 0.006, 5e-4);
  EXPECT_TRUE(*arm.closing());
}

TEST(GantryArmTest, PressingIntoTheTableIsBoundedByTheLead) {
  auto world = Tabletop();
  ASSERT_NE(world, nullptr);
  GantryArm arm = Place(*world, 0.1, 0.1);
  for (int i = 0; i < 30; ++i) {
    ASSERT_TRUE(arm.Act({0, 0, -0.04, 0, 0, 0, 1}).ok());
  }
  auto q = arm.RobotState();
  ASSERT_TRUE(q.ok());
  // The fingertips (2 cm below the grasp point) rest on the table: the
  // servo target stays at most 5 cm below, so the push is bounded.
  EXPECT_GT((*q)[2], 0.018);
  auto z = world->Control("z");
  ASSERT_TRUE(z.ok());
  EXPECT_GE(*z, (*q)[2] - 0.05 - 1e-9);
  auto force = world->ActuatorForce("z");
  ASSERT_TRUE(force.ok());
  EXPECT_LE(std::abs(*force), 40.0 + 1e-9);  // the MJCF's forcerange
}

std::vector<double> Trajectory(MujocoWorld& world, GantryArm& arm) {
  std::vector<double> out;
  for (int i = 0; i < 40; ++i) {
    const double g = i < 10 ? -1 : 1;
    EXPECT_TRUE(arm.Act({0.0, 0.0, i < 10 ? -0.0135 : 0.01, 0, 0, 0, g}).ok());
    auto p = world.BodyPose("cube_red");
    out.insert(out.end(), p->position.begin(), p->position.end());
  }
  return out;
}

TEST(MujocoWorldTest, ARerunAndARestoredSnapshotAreBitwiseIdentical) {
  auto world = Tabletop();
  ASSERT_NE(world, nullptr);
  GantryArm arm = Place(*world, 0.05, 0.0);
  const std::vector<double> first = Trajectory(*world, arm);
  world->Reset();
  GantryArm again = Place(*world, 0.05, 0.0);
  EXPECT_EQ(Trajectory(*world, again), first);
  // The grasp lifted the cube (friction only) during the second half.
  EXPECT_GT(first.back(), 0.1);

  world->Reset();
  GantryArm third = Place(*world, 0.05, 0.0);
  for (int i = 0; i < 5; ++i)
    ASSERT_TRUE(third.Act({0, 0, -0.02, 0, 0, 0, -1}).ok());
  auto snapshot = world->Save();
  for (int i = 0; i < 20; ++i)
    ASSERT_TRUE(third.Act({0, 0, -0.01, 0, 0, 0, 1}).ok());
  const auto after = world->BodyPose("cube_red")->position;
  world->Restore(*snapshot);
  for (int i = 0; i < 20; ++i)
    ASSERT_TRUE(third.Act({0, 0, -0.01, 0, 0, 0, 1}).ok());
  EXPECT_EQ(world->BodyPose("cube_red")->position, after);
}

TEST(MujocoWorldTest, RendersEachCameraWithDepthAndSegmentation) {
  auto world = Tabletop();
  ASSERT_NE(world, nullptr);
  GantryArm arm = Place(*world, 0.05, 0.0);
  auto red = world->GeomId("cube_red");
  ASSERT_TRUE(red.ok());
  std::vector<std::vector<uint8_t>> images;
  for (const char* camera : {"head", "wrist_left", "wrist_right"}) {
    auto image = world->Render({camera, 32, 2, true, true});
    ASSERT_TRUE(image.ok()) << image.status();
    ASSERT_EQ(image->rgb.size(), 32u * 32 * 3);
    ASSERT_EQ(image->depth_m.size(), 32u * 32);
    ASSERT_EQ(image->geom_id.size(), 32u * 32);
    int red_pixels = 0;
    for (int id : image->geom_id) red_pixels += id == *red;
    EXPECT_GT(red_pixels, 0) << camera;  // the cube under the gripper
    for (float d : image->depth_m) {
      EXPECT_TRUE(d > 0.01f && d < 10.f) << camera << " depth " << d;
    }
    images.push_back(image->rgb);
    auto again = world->Render({camera, 32, 2, true, true});
    EXPECT_EQ(again->rgb, image->rgb) << camera;  // rendering is repeatable
    EXPECT_EQ(again->geom_id, image->geom_id) << camera;
  }
  EXPECT_NE(images[0], images[1]);
  EXPECT_NE(images[1], images[2]);
  // The head camera, 1.05 m from the table's centre, sees it at that depth.
  auto head = world->Render({"head", 32, 1, true, false});
  const float centre = head->depth_m[16 * 32 + 16];
  EXPECT_NEAR(centre, 1.04, 0.05);
}

}  // namespace
}  // namespace gcvla::sim

// gcvla_sim_episode: one reach episode in the MuJoCo world, driven by
// gcvla_server from inside the simulator: a thin C++ client (PolicyClient,
// Episode) in the process that steps the physics and renders the views.
//
//   build/sim/mujoco/gcvla_sim_episode --address 127.0.0.1:50051
//       [--cube_xy=0.05,0.06 --effector_xyz=-0.05,-0.15,0.18]
//
// Per replan it prints the step, the server's latency and the grasp point's
// distance to the cube; at the end whether the fingertips reached it (the
// reach predicate of gcvla_sim: within 3 cm horizontally, at most 1 cm above
// the cube's top). Exit 0 when the episode ran, reached or not.

#include <array>
#include <cmath>
#include <iostream>
#include <opencv2/core/mat.hpp>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/status/status.h"
#include "absl/strings/str_format.h"
#include "client/action_columns.h"
#include "client/episode.h"
#include "client/observation_builder.h"
#include "client/policy_client.h"
#include "sim/mujoco/gantry_arm.h"
#include "sim/mujoco/mujoco_world.h"

ABSL_FLAG(std::string, address, "127.0.0.1:50051", "gcvla_server host:port");
ABSL_FLAG(std::string, scene, GCVLA_MUJOCO_SCENE_DIR "/tabletop.xml",
          "MJCF scene (sim/gcvla_sim/mujoco_scenes)");
ABSL_FLAG(std::string, cube, "red", "the cube to reach (body cube_<name>)");
ABSL_FLAG(std::string, instruction, "reach the red cube", "instruction");
ABSL_FLAG(std::string, cube_xy, "0.05,0.06", "the cube's x,y on the table");
ABSL_FLAG(std::string, effector_xyz, "-0.05,-0.15,0.18",
          "the grasp point at the start");
ABSL_FLAG(int, steps, 40, "control ticks");
ABSL_FLAG(int, actions_per_chunk, 5, "rows executed per replan");

namespace {

using gcvla::sim::GantryArm;
using gcvla::sim::MujocoWorld;
namespace v1 = gcvla::v1;

constexpr std::array<const char*, 7> kDims = {"dx",  "dy",  "dz",     "drx",
                                              "dry", "drz", "gripper"};
constexpr std::array<std::pair<const char*, v1::CameraSlot>, 3> kViews = {
    {{"head", v1::CAMERA_SLOT_HEAD},
     {"wrist_left", v1::CAMERA_SLOT_WRIST_LEFT},
     {"wrist_right", v1::CAMERA_SLOT_WRIST_RIGHT}}};

// One observation: the three views at the model's size and the 8-entry
// state, truncated or zero-padded to state_dim.
absl::StatusOr<v1::Observation> Observe(MujocoWorld& world,
                                        const GantryArm& arm,
                                        const v1::ModelInfo& info) {
  v1::Observation obs;
  obs.set_instruction(absl::GetFlag(FLAGS_instruction));
  for (const auto& [camera, slot] : kViews) {
    auto image = world.Render(
        {camera, static_cast<int>(info.image_size()), 2, false, false});
    if (!image.ok()) return image.status();
    cv::Mat rgb(image->size_px, image->size_px, CV_8UC3, image->rgb.data());
    auto encoded =
        gcvla::client::MakeCameraImage(rgb, slot, v1::IMAGE_ENCODING_RGB8);
    if (!encoded.ok()) return encoded.status();
    *obs.add_images() = *std::move(encoded);
  }
  auto q = arm.RobotState();
  if (!q.ok()) return q.status();
  for (uint32_t i = 0; i < info.state_dim(); ++i) {
    obs.add_state(i < q->size() ? static_cast<float>((*q)[i]) : 0.f);
  }
  return obs;
}

// Row r of the chunk as [dx .. gripper] by dim name (0 where absent).
std::vector<double> ActionRow(const v1::ActionChunk& chunk, int r) {
  std::vector<double> row(kDims.size(), 0.0);
  for (const auto& column : gcvla::client::PhysicalActionColumns(chunk)) {
    for (size_t d = 0; d < kDims.size(); ++d) {
      if (column.name == kDims[d]) {
        row[d] = chunk.values(r * chunk.action_dim() + column.index);
      }
    }
  }
  return row;
}

absl::StatusOr<std::vector<double>> ParseVector(const std::string& text,
                                                size_t n, const char* flag) {
  auto v = gcvla::client::ParseFloatList(text);
  if (!v.ok() || v->size() != n) {
    return absl::InvalidArgumentError(
        absl::StrFormat("--%s=%s: expected %d numbers", flag, text, n));
  }
  return std::vector<double>(v->begin(), v->end());
}

absl::Status Run() {
  auto world = MujocoWorld::Create({absl::GetFlag(FLAGS_scene)});
  if (!world.ok()) return world.status();
  auto arm = GantryArm::Create(world->get(), {});
  if (!arm.ok()) return arm.status();
  auto cube_xy = ParseVector(absl::GetFlag(FLAGS_cube_xy), 2, "cube_xy");
  if (!cube_xy.ok()) return cube_xy.status();
  auto start =
      ParseVector(absl::GetFlag(FLAGS_effector_xyz), 3, "effector_xyz");
  if (!start.ok()) return start.status();
  const std::string cube = "cube_" + absl::GetFlag(FLAGS_cube);
  if (auto s = (*world)->SetJointPosition(
          cube, {(*cube_xy)[0], (*cube_xy)[1], 0.02, 1, 0, 0, 0});
      !s.ok()) {
    return s;
  }
  if (auto s = arm->Reset({{(*start)[0], (*start)[1], (*start)[2]}, 0.0});
      !s.ok()) {
    return s;
  }
  (*world)->Forward();

  gcvla::client::PolicyClient::Options options;
  options.address = absl::GetFlag(FLAGS_address);
  auto client = gcvla::client::PolicyClient::Create(options);
  if (!client.ok()) return client.status();
  auto info = (*client)->GetModelInfo();
  if (!info.ok()) return info.status();
  gcvla::client::Episode episode(client->get(), "gcvla-sim-episode/0",
                                 gcvla::client::Episode::Transport::kUnary);
  const int per_chunk = absl::GetFlag(FLAGS_actions_per_chunk);
  bool reached = false;
  for (int tick = 0; tick < absl::GetFlag(FLAGS_steps) && !reached;) {
    auto obs = Observe(**world, *arm, *info);
    if (!obs.ok()) return obs.status();
    auto response = episode.Step(*std::move(obs));
    if (!response.ok()) return response.status();
    for (int r = 0; r < per_chunk && tick < absl::GetFlag(FLAGS_steps) &&
                    r < static_cast<int>(response->actions().horizon());
         ++r, ++tick) {
      if (auto s = arm->Act(ActionRow(response->actions(), r)); !s.ok()) {
        return s;
      }
      auto grasp = (*world)->BodyPose("wrist");
      auto target = (*world)->BodyPose(cube);
      if (!grasp.ok() || !target.ok()) return grasp.status();
      const double dxy = std::hypot(grasp->position[0] - target->position[0],
                                    grasp->position[1] - target->position[1]);
      const double above =
          (grasp->position[2] - 0.02) - (target->position[2] + 0.02);
      reached = dxy <= 0.03 && above <= 0.01;
      if (r == 0) {
        std::cout << absl::StrFormat(
            "step %d tick %d: %.1f ms, grasp point %.3f m from the cube "
            "(fingertips %.3f m above its top)\n",
            episode.step() - 1, tick, response->timing().total_us() / 1e3, dxy,
            above);
      }
      if (reached) break;
    }
  }
  std::cout << (reached ? "reached the cube\n" : "did not reach the cube\n");
  return absl::OkStatus();
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "One reach episode in the MuJoCo world against gcvla_server");
  absl::ParseCommandLine(argc, argv);
  if (absl::Status s = Run(); !s.ok()) {
    std::cerr << "gcvla_sim_episode: " << s << "\n";
    return 1;
  }
  return 0;
}

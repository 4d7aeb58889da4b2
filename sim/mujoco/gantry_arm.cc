#include "sim/mujoco/gantry_arm.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_format.h"

namespace gcvla::sim {
namespace {

constexpr const char* kAxes[4] = {"x", "y", "z", "yaw"};
constexpr double kFingerOpenOffsetM = 0.04;  // finger body offset, open

double WrapAngle(double a) {
  return a - 2.0 * M_PI * std::floor((a + M_PI) / (2.0 * M_PI));
}

}  // namespace

absl::StatusOr<GantryArm> GantryArm::Create(MujocoWorld* world,
                                            const Options& options) {
  if (options.substeps_per_tick < 1 || !(options.max_step_m > 0) ||
      !(options.max_yaw_rad > 0) || !(options.max_lead_m > 0) ||
      !(options.max_lead_rad > 0)) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "GantryArm options: substeps_per_tick %d must be >= 1 and the step "
        "and lead limits > 0",
        options.substeps_per_tick));
  }
  for (const char* name :
       {"x", "y", "z", "yaw", "finger_left", "finger_right"}) {
    if (auto q = world->JointPosition(name); !q.ok()) return q.status();
  }
  return GantryArm(world, options);
}

absl::Status GantryArm::Reset(const Pose& pose) {
  const std::array<double, 4> target = {pose.position_m[0], pose.position_m[1],
                                        pose.position_m[2], pose.yaw_rad};
  for (int i = 0; i < 4; ++i) {
    if (auto s = world_->SetJointPosition(kAxes[i], {target[i]}); !s.ok()) {
      return s;
    }
  }
  const double finger = pose.open ? 0.0 : options_.finger_shut_m;
  for (const char* f : {"finger_left", "finger_right"}) {
    if (auto s = world_->SetJointPosition(f, {finger}); !s.ok()) return s;
  }
  return SetTargets(target, !pose.open);
}

absl::Status GantryArm::SetTargets(const std::array<double, 4>& target,
                                   bool closing) {
  for (int i = 0; i < 4; ++i) {
    if (auto s = world_->SetControl(kAxes[i], target[i]); !s.ok()) return s;
  }
  const double finger = closing ? options_.finger_shut_m : 0.0;
  for (const char* f : {"finger_left", "finger_right"}) {
    if (auto s = world_->SetControl(f, finger); !s.ok()) return s;
  }
  return absl::OkStatus();
}

absl::StatusOr<bool> GantryArm::closing() const {
  auto finger = world_->Control("finger_left");
  if (!finger.ok()) return finger.status();
  return *finger > 0.0;
}

absl::Status GantryArm::Act(absl::Span<const double> action) {
  if (action.size() != 7) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "action has %d entries, expected 7 [dx dy dz drx dry drz gripper]",
        action.size()));
  }
  for (size_t i = 0; i < action.size(); ++i) {
    if (!std::isfinite(action[i])) {
      return absl::InvalidArgumentError(
          absl::StrFormat("action[%d] = %g is not finite", i, action[i]));
    }
  }
  const double o = options_.workspace_half_m;
  const std::array<double, 4> low = {-o, -o, 0.0, -1e9};
  const std::array<double, 4> high = {o, o, options_.workspace_top_m, 1e9};
  const std::array<double, 4> delta = {
      std::clamp(action[0], -options_.max_step_m, options_.max_step_m),
      std::clamp(action[1], -options_.max_step_m, options_.max_step_m),
      std::clamp(action[2], -options_.max_step_m, options_.max_step_m),
      std::clamp(action[5], -options_.max_yaw_rad, options_.max_yaw_rad)};
  std::array<double, 4> target;
  for (int i = 0; i < 4; ++i) {
    auto q = world_->JointPosition(kAxes[i]);
    if (!q.ok()) return q.status();
    auto previous = world_->Control(kAxes[i]);
    if (!previous.ok()) return previous.status();
    const double lead = i < 3 ? options_.max_lead_m : options_.max_lead_rad;
    const double t = std::clamp(*previous + delta[i], low[i], high[i]);
    target[i] = std::clamp(t, (*q)[0] - lead, (*q)[0] + lead);
  }
  if (auto s = SetTargets(target, action[6] > 0.0); !s.ok()) return s;
  return world_->Step(options_.substeps_per_tick);
}

absl::StatusOr<std::array<double, 8>> GantryArm::RobotState() const {
  std::array<double, 8> q{};
  for (int i = 0; i < 4; ++i) {
    auto v = world_->JointPosition(kAxes[i]);
    if (!v.ok()) return v.status();
    q[i < 3 ? i : 5] = i < 3 ? (*v)[0] : WrapAngle((*v)[0]);
  }
  auto left = world_->JointPosition("finger_left");
  if (!left.ok()) return left.status();
  auto right = world_->JointPosition("finger_right");
  if (!right.ok()) return right.status();
  const double w = kFingerOpenOffsetM - 0.5 * ((*left)[0] + (*right)[0]);
  q[6] = w;
  q[7] = -w;
  return q;
}

}  // namespace gcvla::sim

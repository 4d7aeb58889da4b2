#ifndef GCVLA_SIM_MUJOCO_GANTRY_ARM_H_
#define GCVLA_SIM_MUJOCO_GANTRY_ARM_H_

#include <array>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "sim/mujoco/mujoco_world.h"

namespace gcvla::sim {

// The 4-DoF gantry and parallel gripper of
// sim/gcvla_sim/mujoco_scenes/gantry_table.xml driven by the simulator's action
// rows: [dx, dy, dz, drx, dry, drz, gripper] per control tick (sim/README.md,
// "Action"), the same convention as the kinematic world. A tick moves the servo
// targets of x, y, z and yaw by the clipped deltas, commands the fingers shut
// (gripper > 0) or open, and runs `substeps_per_tick` physics steps. The
// targets lead the measured joints by at most `max_lead_m` (`max_lead_rad`), so
// an arm blocked by the table or a cube presses with a bounded force instead of
// winding up. The servo targets live in the world's controls (so a
// MujocoWorld::Snapshot holds them too); the arm keeps only a pointer to the
// world, which must outlive it. One thread at a time, as the world.
class GantryArm {
 public:
  struct Options {
    int substeps_per_tick = 25;  // 25 x 2 ms = 50 ms, LIBERO's 20 Hz
    double max_step_m = 0.04;    // per axis per tick
    double max_yaw_rad = 0.3;    // per tick
    double max_lead_m = 0.05;    // servo target ahead of the measured joint
    double max_lead_rad = 0.5;
    double workspace_half_m = 0.28;  // x, y limits of the grasp point
    double workspace_top_m = 0.35;   // z limit
    double finger_shut_m = 0.034;    // finger joint target when closing
  };

  // The effector pose for a reset.
  struct Pose {
    std::array<double, 3> position_m;  // grasp point
    double yaw_rad = 0.0;
    bool open = true;
  };

  static absl::StatusOr<GantryArm> Create(MujocoWorld* world,
                                          const Options& options);

  // Joints and servo targets at `pose`, zero velocity; the caller runs
  // world->Forward() once everything else is placed.
  absl::Status Reset(const Pose& pose);
  // One control tick (see the class comment). INVALID_ARGUMENT unless the
  // action has 7 finite entries.
  absl::Status Act(absl::Span<const double> action);
  // LIBERO's 8 entries: grasp point (3), axis-angle [0, 0, yaw] (3; yaw
  // wrapped to [-pi, pi)), finger offsets from the axis (+w, -w), metres.
  absl::StatusOr<std::array<double, 8>> RobotState() const;
  // Whether the fingers are commanded shut.
  absl::StatusOr<bool> closing() const;

 private:
  GantryArm(MujocoWorld* world, const Options& options)
      : world_(world), options_(options) {}
  absl::Status SetTargets(const std::array<double, 4>& target, bool closing);

  MujocoWorld* world_;
  Options options_;
};

}  // namespace gcvla::sim

#endif  // GCVLA_SIM_MUJOCO_GANTRY_ARM_H_

#ifndef GCVLA_SIM_MUJOCO_MUJOCO_WORLD_H_
#define GCVLA_SIM_MUJOCO_MUJOCO_WORLD_H_

#include <mujoco/mujoco.h>

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"
#include "sim/mujoco/egl_context.h"

namespace gcvla::sim {

// One MuJoCo world loaded from an MJCF file: its mjModel and mjData, and,
// from the first Render(), an EGL context with MuJoCo's renderer. Knows
// nothing of tasks: joints, actuators, bodies, geoms and cameras are named
// as the MJCF names them, and every name is checked (NOT_FOUND quoting it).
// Not thread-safe: one thread at a time (Render binds its GL context to the
// calling thread and releases it before returning, so successive calls may
// come from different threads). Deterministic: the same Reset, setters and
// controls give bitwise the same trajectory on one machine and build.
class MujocoWorld {
 public:
  struct Options {
    std::string model_path;  // MJCF file; its includes resolve beside it
  };

  struct Pose {
    std::array<double, 3> position;    // world frame, metres
    std::array<double, 4> quaternion;  // w, x, y, z
  };

  struct Contact {
    int count = 0;              // active contacts between the two bodies
    double normal_force = 0.0;  // sum of their normal forces, newtons
  };

  struct RenderRequest {
    std::string camera;
    int size_px = 32;           // square image; size_px * supersample must fit
                                // the MJCF's visual/global offwidth/offheight
    int supersample = 1;        // RGB drawn at k x size and box-filtered down
    bool depth = false;         // also metres along the optical axis
    bool segmentation = false;  // also the geom id of each pixel, -1 none
  };

  struct Image {
    int size_px = 0;
    std::vector<uint8_t> rgb;      // size^2 * 3, row 0 at the top
    std::vector<float> depth_m;    // size^2 when requested
    std::vector<int32_t> geom_id;  // size^2 when requested
  };

  // Snapshot of the whole mjData (mj_copyData): Restore() continues from it
  // bitwise as the world it was taken from would have.
  class Snapshot {
   public:
    ~Snapshot();

   private:
    friend class MujocoWorld;
    explicit Snapshot(mjData* data) : data_(data) {}
    mjData* data_;
  };

  // INVALID_ARGUMENT naming the file and MuJoCo's parse or compile error.
  static absl::StatusOr<std::unique_ptr<MujocoWorld>> Create(
      const Options& options);
  ~MujocoWorld();

  MujocoWorld(const MujocoWorld&) = delete;
  MujocoWorld& operator=(const MujocoWorld&) = delete;

  // mj_resetData (the MJCF's default pose, zero velocity, zero controls,
  // time 0, no warm start) then mj_forward.
  void Reset();
  // Setters for a reset: positions of a joint (free: 7, ball: 4, slide and
  // hinge: 1) with its velocity zeroed, and a mocap body's pose. Call
  // Forward() after them so poses and contacts are current.
  absl::Status SetJointPosition(absl::string_view joint,
                                absl::Span<const double> qpos);
  absl::Status SetMocapPose(absl::string_view body, const Pose& pose);
  void Forward();

  absl::Status SetControl(absl::string_view actuator, double value);
  absl::StatusOr<double> Control(absl::string_view actuator) const;
  // `substeps` calls of mj_step (>= 1) with the controls held.
  absl::Status Step(int substeps);

  absl::StatusOr<std::vector<double>> JointPosition(
      absl::string_view joint) const;
  absl::StatusOr<std::vector<double>> JointVelocity(
      absl::string_view joint) const;
  absl::StatusOr<Pose> BodyPose(absl::string_view body) const;
  // Linear velocity of a body's frame origin, world frame, m/s.
  absl::StatusOr<std::array<double, 3>> BodyLinearVelocity(
      absl::string_view body) const;
  absl::StatusOr<Contact> ContactBetween(absl::string_view body_a,
                                         absl::string_view body_b) const;
  absl::StatusOr<int> GeomId(absl::string_view geom) const;
  // The actuator's last force (after its forcerange), N or N m.
  absl::StatusOr<double> ActuatorForce(absl::string_view actuator) const;
  double time_s() const { return data_->time; }
  double timestep_s() const { return model_->opt.timestep; }

  absl::StatusOr<Image> Render(const RenderRequest& request);

  std::unique_ptr<Snapshot> Save() const;
  void Restore(const Snapshot& snapshot);

 private:
  MujocoWorld(mjModel* model, mjData* data) : model_(model), data_(data) {}
  absl::StatusOr<int> Id(mjtObj type, absl::string_view name,
                         const char* what) const;
  absl::Status EnsureRenderer();
  absl::Status Draw(int camera_id, int size_px, bool segmentation);

  mjModel* const model_;
  mjData* const data_;
  // The renderer, created by the first Render().
  std::unique_ptr<EglContext> gl_;
  bool renderer_ready_ = false;
  mjvScene scene_;
  mjrContext context_;
  mjvOption option_;
  mjvCamera camera_;
};

}  // namespace gcvla::sim

#endif  // GCVLA_SIM_MUJOCO_MUJOCO_WORLD_H_

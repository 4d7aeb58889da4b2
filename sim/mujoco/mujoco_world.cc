#include "sim/mujoco/mujoco_world.h"

#include <algorithm>
#include <cmath>
#include <unordered_map>
#include <utility>

#include "absl/strings/str_format.h"

namespace gcvla::sim {
namespace {

// qpos entries of a joint by type (mjtJoint order: free, ball, slide, hinge).
int QposWidth(int joint_type) {
  switch (joint_type) {
    case mjJNT_FREE:
      return 7;
    case mjJNT_BALL:
      return 4;
    default:
      return 1;
  }
}

int DofWidth(int joint_type) {
  switch (joint_type) {
    case mjJNT_FREE:
      return 6;
    case mjJNT_BALL:
      return 3;
    default:
      return 1;
  }
}

}  // namespace

MujocoWorld::Snapshot::~Snapshot() { mj_deleteData(data_); }

absl::StatusOr<std::unique_ptr<MujocoWorld>> MujocoWorld::Create(
    const Options& options) {
  char error[1000] = "";
  mjModel* model =
      mj_loadXML(options.model_path.c_str(), nullptr, error, sizeof(error));
  if (model == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrFormat("model_path %s: %s", options.model_path, error));
  }
  mjData* data = mj_makeData(model);
  if (data == nullptr) {
    mj_deleteModel(model);
    return absl::ResourceExhaustedError(absl::StrFormat(
        "model_path %s: mj_makeData failed", options.model_path));
  }
  auto world = std::unique_ptr<MujocoWorld>(new MujocoWorld(model, data));
  world->Reset();
  return world;
}

MujocoWorld::~MujocoWorld() {
  if (renderer_ready_) {
    if (gl_->MakeCurrent().ok()) {
      mjr_freeContext(&context_);
      gl_->Release();
    }
    mjv_freeScene(&scene_);
  }
  gl_.reset();
  mj_deleteData(data_);
  mj_deleteModel(model_);
}

absl::StatusOr<int> MujocoWorld::Id(mjtObj type, absl::string_view name,
                                    const char* what) const {
  const std::string text(name);
  const int id = mj_name2id(model_, type, text.c_str());
  if (id < 0) {
    return absl::NotFoundError(
        absl::StrFormat("%s %s: not in the model", what, text));
  }
  return id;
}

void MujocoWorld::Reset() {
  mj_resetData(model_, data_);
  mj_forward(model_, data_);
}

absl::Status MujocoWorld::SetJointPosition(absl::string_view joint,
                                           absl::Span<const double> qpos) {
  auto id = Id(mjOBJ_JOINT, joint, "joint");
  if (!id.ok()) return id.status();
  const int type = model_->jnt_type[*id];
  if (static_cast<int>(qpos.size()) != QposWidth(type)) {
    return absl::InvalidArgumentError(
        absl::StrFormat("joint %s: %d position entries, expected %d",
                        std::string(joint), qpos.size(), QposWidth(type)));
  }
  for (double v : qpos) {
    if (!std::isfinite(v)) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "joint %s: position %g is not finite", std::string(joint), v));
    }
  }
  std::copy(qpos.begin(), qpos.end(), data_->qpos + model_->jnt_qposadr[*id]);
  std::fill_n(data_->qvel + model_->jnt_dofadr[*id], DofWidth(type), 0.0);
  return absl::OkStatus();
}

absl::Status MujocoWorld::SetMocapPose(absl::string_view body,
                                       const Pose& pose) {
  auto id = Id(mjOBJ_BODY, body, "body");
  if (!id.ok()) return id.status();
  const int mocap = model_->body_mocapid[*id];
  if (mocap < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("body %s is not a mocap body", std::string(body)));
  }
  std::copy(pose.position.begin(), pose.position.end(),
            data_->mocap_pos + 3 * mocap);
  std::copy(pose.quaternion.begin(), pose.quaternion.end(),
            data_->mocap_quat + 4 * mocap);
  return absl::OkStatus();
}

void MujocoWorld::Forward() { mj_forward(model_, data_); }

absl::Status MujocoWorld::SetControl(absl::string_view actuator, double value) {
  auto id = Id(mjOBJ_ACTUATOR, actuator, "actuator");
  if (!id.ok()) return id.status();
  if (!std::isfinite(value)) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "actuator %s: control %g is not finite", std::string(actuator), value));
  }
  data_->ctrl[*id] = value;
  return absl::OkStatus();
}

absl::StatusOr<double> MujocoWorld::Control(absl::string_view actuator) const {
  auto id = Id(mjOBJ_ACTUATOR, actuator, "actuator");
  if (!id.ok()) return id.status();
  return data_->ctrl[*id];
}

absl::Status MujocoWorld::Step(int substeps) {
  if (substeps < 1) {
    return absl::InvalidArgumentError(
        absl::StrFormat("substeps %d must be >= 1", substeps));
  }
  for (int i = 0; i < substeps; ++i) mj_step(model_, data_);
  for (int i = 0; i < model_->nq; ++i) {
    if (!std::isfinite(data_->qpos[i])) {
      return absl::InternalError(
          absl::StrFormat("simulation diverged at t = %g s (qpos[%d] = %g)",
                          data_->time, i, data_->qpos[i]));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<double>> MujocoWorld::JointPosition(
    absl::string_view joint) const {
  auto id = Id(mjOBJ_JOINT, joint, "joint");
  if (!id.ok()) return id.status();
  const double* q = data_->qpos + model_->jnt_qposadr[*id];
  return std::vector<double>(q, q + QposWidth(model_->jnt_type[*id]));
}

absl::StatusOr<std::vector<double>> MujocoWorld::JointVelocity(
    absl::string_view joint) const {
  auto id = Id(mjOBJ_JOINT, joint, "joint");
  if (!id.ok()) return id.status();
  const double* v = data_->qvel + model_->jnt_dofadr[*id];
  return std::vector<double>(v, v + DofWidth(model_->jnt_type[*id]));
}

absl::StatusOr<MujocoWorld::Pose> MujocoWorld::BodyPose(
    absl::string_view body) const {
  auto id = Id(mjOBJ_BODY, body, "body");
  if (!id.ok()) return id.status();
  Pose pose;
  std::copy_n(data_->xpos + 3 * *id, 3, pose.position.begin());
  std::copy_n(data_->xquat + 4 * *id, 4, pose.quaternion.begin());
  return pose;
}

absl::StatusOr<std::array<double, 3>> MujocoWorld::BodyLinearVelocity(
    absl::string_view body) const {
  auto id = Id(mjOBJ_BODY, body, "body");
  if (!id.ok()) return id.status();
  mjtNum velocity[6];  // rotational, then translational
  mj_objectVelocity(model_, data_, mjOBJ_BODY, *id, velocity, 0);
  return std::array<double, 3>{velocity[3], velocity[4], velocity[5]};
}

absl::StatusOr<MujocoWorld::Contact> MujocoWorld::ContactBetween(
    absl::string_view body_a, absl::string_view body_b) const {
  auto a = Id(mjOBJ_BODY, body_a, "body");
  if (!a.ok()) return a.status();
  auto b = Id(mjOBJ_BODY, body_b, "body");
  if (!b.ok()) return b.status();
  Contact out;
  for (int i = 0; i < data_->ncon; ++i) {
    const mjContact& c = data_->contact[i];
    const int g1 = model_->geom_bodyid[c.geom1];
    const int g2 = model_->geom_bodyid[c.geom2];
    if (!((g1 == *a && g2 == *b) || (g1 == *b && g2 == *a))) continue;
    if (c.exclude != 0 || c.efc_address < 0) continue;  // not active
    mjtNum force[6];
    mj_contactForce(model_, data_, i, force);
    ++out.count;
    out.normal_force += force[0];
  }
  return out;
}

absl::StatusOr<int> MujocoWorld::GeomId(absl::string_view geom) const {
  return Id(mjOBJ_GEOM, geom, "geom");
}

absl::StatusOr<double> MujocoWorld::ActuatorForce(
    absl::string_view actuator) const {
  auto id = Id(mjOBJ_ACTUATOR, actuator, "actuator");
  if (!id.ok()) return id.status();
  return data_->actuator_force[*id];
}

std::unique_ptr<MujocoWorld::Snapshot> MujocoWorld::Save() const {
  return std::unique_ptr<Snapshot>(
      new Snapshot(mj_copyData(nullptr, model_, data_)));
}

void MujocoWorld::Restore(const Snapshot& snapshot) {
  mj_copyData(data_, model_, snapshot.data_);
}

// ---- rendering -------------------------------------------------------------

absl::Status MujocoWorld::EnsureRenderer() {
  if (renderer_ready_) return absl::OkStatus();
  if (gl_ == nullptr) {
    auto gl = EglContext::Create();
    if (!gl.ok()) return gl.status();
    gl_ = *std::move(gl);
  }
  if (auto s = gl_->MakeCurrent(); !s.ok()) return s;
  mjv_defaultScene(&scene_);
  mjv_defaultOption(&option_);
  mjv_defaultCamera(&camera_);
  mjr_defaultContext(&context_);
  mjv_makeScene(model_, &scene_, 1000);
  mjr_makeContext(model_, &context_, mjFONTSCALE_50);
  mjr_setBuffer(mjFB_OFFSCREEN, &context_);
  const bool ok = context_.currentBuffer == mjFB_OFFSCREEN;
  gl_->Release();
  if (!ok) {
    return absl::UnavailableError(
        "MuJoCo: the offscreen framebuffer is not available in this GL "
        "context");
  }
  renderer_ready_ = true;
  return absl::OkStatus();
}

absl::Status MujocoWorld::Draw(int camera_id, int size_px, bool segmentation) {
  camera_.type = mjCAMERA_FIXED;
  camera_.fixedcamid = camera_id;
  mjv_updateScene(model_, data_, &option_, nullptr, &camera_, mjCAT_ALL,
                  &scene_);
  scene_.flags[mjRND_SEGMENT] = segmentation;
  scene_.flags[mjRND_IDCOLOR] = segmentation;
  mjr_setBuffer(mjFB_OFFSCREEN, &context_);
  mjr_render(mjrRect{0, 0, size_px, size_px}, &scene_, &context_);
  return absl::OkStatus();
}

namespace {

// OpenGL's rows run bottom-up; images here run top-down.
template <typename T>
void FlipRows(std::vector<T>* pixels, int size_px, int channels) {
  const int row = size_px * channels;
  for (int y = 0; y < size_px / 2; ++y) {
    std::swap_ranges(pixels->begin() + y * row, pixels->begin() + (y + 1) * row,
                     pixels->begin() + (size_px - 1 - y) * row);
  }
}

std::vector<uint8_t> BoxFilter(const std::vector<uint8_t>& big, int size_px,
                               int k) {
  std::vector<uint8_t> out(size_px * size_px * 3);
  const int big_px = size_px * k;
  for (int y = 0; y < size_px; ++y) {
    for (int x = 0; x < size_px; ++x) {
      for (int c = 0; c < 3; ++c) {
        int sum = 0;
        for (int dy = 0; dy < k; ++dy) {
          for (int dx = 0; dx < k; ++dx) {
            sum += big[((y * k + dy) * big_px + x * k + dx) * 3 + c];
          }
        }
        out[(y * size_px + x) * 3 + c] =
            static_cast<uint8_t>((sum + k * k / 2) / (k * k));
      }
    }
  }
  return out;
}

}  // namespace

absl::StatusOr<MujocoWorld::Image> MujocoWorld::Render(
    const RenderRequest& request) {
  auto camera = Id(mjOBJ_CAMERA, request.camera, "camera");
  if (!camera.ok()) return camera.status();
  const int k = request.supersample;
  const int limit =
      std::min(model_->vis.global.offwidth, model_->vis.global.offheight);
  if (request.size_px < 1 || k < 1 || request.size_px * k > limit) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "camera %s: size_px %d x supersample %d must be in [1, %d] (the "
        "MJCF's visual/global offwidth, offheight)",
        request.camera, request.size_px, k, limit));
  }
  if (auto s = EnsureRenderer(); !s.ok()) return s;
  if (auto s = gl_->MakeCurrent(); !s.ok()) return s;
  const int n = request.size_px;
  Image image;
  image.size_px = n;
  std::vector<uint8_t> rgb(n * k * n * k * 3);
  Draw(*camera, n * k, false).IgnoreError();
  mjr_readPixels(rgb.data(), nullptr, mjrRect{0, 0, n * k, n * k}, &context_);
  FlipRows(&rgb, n * k, 3);
  image.rgb = k == 1 ? std::move(rgb) : BoxFilter(rgb, n, k);
  if (request.depth) {
    image.depth_m.resize(n * n);
    if (k != 1) Draw(*camera, n, false).IgnoreError();
    mjr_readPixels(nullptr, image.depth_m.data(), mjrRect{0, 0, n, n},
                   &context_);
    FlipRows(&image.depth_m, n, 1);
    // The depth buffer holds d in [0, 1], non-linear in distance; MuJoCo's
    // projection gives distance = near / (1 - d (1 - near / far)).
    const double extent = model_->stat.extent;
    const double near = model_->vis.map.znear * extent;
    const double far = model_->vis.map.zfar * extent;
    for (float& d : image.depth_m) {
      d = static_cast<float>(near / (1.0 - d * (1.0 - near / far)));
    }
  }
  if (request.segmentation) {
    std::vector<uint8_t> ids(n * n * 3);
    Draw(*camera, n, true).IgnoreError();
    mjr_readPixels(ids.data(), nullptr, mjrRect{0, 0, n, n}, &context_);
    FlipRows(&ids, n, 3);
    std::unordered_map<int, int> geom_of_segment;
    for (int i = 0; i < scene_.ngeom; ++i) {
      const mjvGeom& g = scene_.geoms[i];
      if (g.objtype == mjOBJ_GEOM) geom_of_segment[g.segid] = g.objid;
    }
    image.geom_id.resize(n * n);
    for (int p = 0; p < n * n; ++p) {
      const int segment =
          ids[3 * p] + (ids[3 * p + 1] << 8) + (ids[3 * p + 2] << 16) - 1;
      auto it = geom_of_segment.find(segment);
      image.geom_id[p] = it == geom_of_segment.end() ? -1 : it->second;
    }
  }
  gl_->Release();
  return image;
}

}  // namespace gcvla::sim

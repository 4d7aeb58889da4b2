// gcvla_mujoco: the Python face of MujocoWorld (pybind11). Arrays come back
// as numpy arrays that own their data; statuses become exceptions (NOT_FOUND
// -> KeyError, INVALID_ARGUMENT -> ValueError, else RuntimeError). step()
// and render() release the GIL, so episodes on several Python threads, one
// World each, simulate and render in parallel.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "sim/mujoco/gantry_arm.h"
#include "sim/mujoco/mujoco_world.h"

namespace py = pybind11;
using gcvla::sim::GantryArm;
using gcvla::sim::MujocoWorld;

namespace {

[[noreturn]] void Raise(const absl::Status& status) {
  const std::string text(status.message());
  if (absl::IsNotFound(status)) throw py::key_error(text);
  if (absl::IsInvalidArgument(status)) throw py::value_error(text);
  throw std::runtime_error(text);
}

void Check(const absl::Status& status) {
  if (!status.ok()) Raise(status);
}

template <typename T>
T Value(absl::StatusOr<T> value) {
  if (!value.ok()) Raise(value.status());
  return *std::move(value);
}

template <typename T>
py::array_t<T> ToArray(std::vector<T> values, std::vector<py::ssize_t> shape) {
  auto* owned = new std::vector<T>(std::move(values));
  py::capsule free(owned,
                   [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>(shape, owned->data(), free);
}

py::array_t<double> ToArray(const double* values, int n) {
  return ToArray(std::vector<double>(values, values + n), {n});
}

// The Python object. Like MujocoWorld, used by one thread at a time (the
// Python side keeps one World per episode thread).
class PyWorld {
 public:
  explicit PyWorld(const std::string& model_path)
      : world_(Value(MujocoWorld::Create({model_path}))) {}

  MujocoWorld& world() { return *world_; }

 private:
  std::unique_ptr<MujocoWorld> world_;
};

using Snapshot = MujocoWorld::Snapshot;

}  // namespace

PYBIND11_MODULE(gcvla_mujoco, m) {
  m.doc() =
      "MuJoCo world for gcvla_sim: reset, step, render, poses "
      "(sim/mujoco/mujoco_world.h)";
  py::class_<Snapshot, std::shared_ptr<Snapshot>>(m, "Snapshot");
  py::class_<PyWorld>(m, "World")
      .def(py::init<const std::string&>(), py::arg("model_path"))
      .def("reset", [](PyWorld& w) { w.world().Reset(); })
      .def("forward", [](PyWorld& w) { w.world().Forward(); })
      .def("set_joint_position",
           [](PyWorld& w, const std::string& joint,
              const std::vector<double>& qpos) {
             Check(w.world().SetJointPosition(joint, qpos));
           })
      .def("set_mocap_pose",
           [](PyWorld& w, const std::string& body,
              const std::array<double, 3>& position,
              const std::array<double, 4>& quaternion) {
             Check(w.world().SetMocapPose(body, {position, quaternion}));
           })
      .def("set_control",
           [](PyWorld& w, const std::string& actuator, double value) {
             Check(w.world().SetControl(actuator, value));
           })
      .def(
          "step",
          [](PyWorld& w, int substeps) {
            absl::Status status;
            {
              py::gil_scoped_release release;
              status = w.world().Step(substeps);
            }
            Check(status);
          },
          py::arg("substeps"))
      .def("joint_position",
           [](PyWorld& w, const std::string& joint) {
             auto q = Value(w.world().JointPosition(joint));
             return ToArray(q.data(), static_cast<int>(q.size()));
           })
      .def("joint_velocity",
           [](PyWorld& w, const std::string& joint) {
             auto v = Value(w.world().JointVelocity(joint));
             return ToArray(v.data(), static_cast<int>(v.size()));
           })
      .def(
          "body_pose",
          [](PyWorld& w, const std::string& body) {
            auto pose = Value(w.world().BodyPose(body));
            return py::make_tuple(ToArray(pose.position.data(), 3),
                                  ToArray(pose.quaternion.data(), 4));
          },
          "-> (position (3,), quaternion w x y z (4,)), world frame")
      .def("body_linear_velocity",
           [](PyWorld& w, const std::string& body) {
             auto v = Value(w.world().BodyLinearVelocity(body));
             return ToArray(v.data(), 3);
           })
      .def(
          "contact_between",
          [](PyWorld& w, const std::string& a, const std::string& b) {
            auto c = Value(w.world().ContactBetween(a, b));
            return py::make_tuple(c.count, c.normal_force);
          },
          "-> (active contacts, summed normal force N) between two bodies")
      .def("geom_id",
           [](PyWorld& w, const std::string& geom) {
             return Value(w.world().GeomId(geom));
           })
      .def("actuator_force",
           [](PyWorld& w, const std::string& actuator) {
             return Value(w.world().ActuatorForce(actuator));
           })
      .def_property_readonly("time_s",
                             [](PyWorld& w) { return w.world().time_s(); })
      .def_property_readonly("timestep_s",
                             [](PyWorld& w) { return w.world().timestep_s(); })
      .def("save",
           [](PyWorld& w) {
             return std::shared_ptr<Snapshot>(w.world().Save());
           })
      .def("restore",
           [](PyWorld& w, const Snapshot& snapshot) {
             w.world().Restore(snapshot);
           })
      .def(
          "render",
          [](PyWorld& w, const std::string& camera, int size_px,
             int supersample, bool depth, bool segmentation) {
            MujocoWorld::RenderRequest request{camera, size_px, supersample,
                                               depth, segmentation};
            absl::StatusOr<MujocoWorld::Image> image;
            {
              py::gil_scoped_release release;
              image = w.world().Render(request);
            }
            MujocoWorld::Image out = Value(std::move(image));
            const py::ssize_t n = out.size_px;
            py::object d = py::none(), s = py::none();
            if (depth) d = ToArray(std::move(out.depth_m), {n, n});
            if (segmentation) s = ToArray(std::move(out.geom_id), {n, n});
            return py::make_tuple(ToArray(std::move(out.rgb), {n, n, 3}), d, s);
          },
          py::arg("camera"), py::arg("size_px"), py::arg("supersample") = 1,
          py::arg("depth") = false, py::arg("segmentation") = false,
          "-> (rgb (n, n, 3) uint8, depth metres (n, n) float32 or None, "
          "geom id per pixel (n, n) int32 or None; -1 where none)");
  py::class_<GantryArm>(m, "GantryArm")
      .def(py::init([](PyWorld& w, int substeps_per_tick) {
             GantryArm::Options options;
             options.substeps_per_tick = substeps_per_tick;
             return Value(GantryArm::Create(&w.world(), options));
           }),
           py::arg("world"), py::arg("substeps_per_tick") = 25,
           py::keep_alive<1, 2>())
      .def(
          "reset",
          [](GantryArm& arm, const std::array<double, 3>& position_m,
             double yaw_rad, bool open) {
            Check(arm.Reset({position_m, yaw_rad, open}));
          },
          py::arg("position_m"), py::arg("yaw_rad"), py::arg("open") = true)
      .def(
          "act",
          [](GantryArm& arm, const std::vector<double>& action) {
            absl::Status status;
            {
              py::gil_scoped_release release;
              status = arm.Act(action);
            }
            Check(status);
          },
          "one control tick: [dx dy dz drx dry drz gripper]")
      .def("robot_state",
           [](const GantryArm& arm) {
             auto q = Value(arm.RobotState());
             return ToArray(q.data(), 8);
           })
      .def_property_readonly(
          "closing", [](const GantryArm& arm) { return Value(arm.closing()); });
}

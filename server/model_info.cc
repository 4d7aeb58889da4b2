#include "server/model_info.h"

#include "server/proto_enums.h"

namespace gcvla {

v1::ModelInfo MakeModelInfo(const ModelConfig& config,
                            const std::string& fingerprint,
                            const std::string& config_json,
                            const RequestLimits& limits) {
  v1::ModelInfo info;
  info.set_config_name(config.name);
  info.set_fingerprint(fingerprint);
  info.set_config_json(config_json);
  info.set_image_size(config.image_size);
  // The spelling config.json uses for image.resize_policy.
  info.set_resize_policy(
      config.resize_policy == ResizePolicy::kStretch ? "stretch" : "letterbox");
  for (int view = 0; view < kNumViews; ++view) {
    info.add_camera_slots(ToProto(kCameraSlotRows, view));
  }
  info.set_state_dim(config.state_dim);
  info.set_max_instruction_bytes(limits.max_instruction_bytes);
  info.set_action_horizon(config.action_horizon);
  info.set_action_dim(config.action_dim);
  for (int dim : config.physical_dims) info.add_physical_dims(dim);
  for (const std::string& name : config.dim_names) info.add_dim_names(name);
  info.set_flow_steps(config.flow_steps);
  info.set_residual_scale_epsilon(config.residual_scale_epsilon);
  info.set_selection_margin(config.selection_margin);
  info.set_router_threshold(config.router_threshold);
  return info;
}

}  // namespace gcvla

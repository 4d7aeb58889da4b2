#include "client/response_json.h"

#include <algorithm>
#include <charconv>
#include <cstddef>
#include <cstdlib>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/observation_builder.h"

namespace gcvla::client {
namespace {

using nlohmann::json;

// The double whose shortest decimal form is the float's shortest form, so
// the JSON shows what the server computed, not float-to-double noise.
json FloatJson(float value) {
  char buffer[32];
  const std::to_chars_result result =
      std::to_chars(buffer, buffer + sizeof(buffer), value);
  *result.ptr = '\0';
  return std::strtod(buffer, nullptr);
}

template <typename Floats>
json FloatArray(const Floats& values) {
  json array = json::array();
  for (float value : values) array.push_back(FloatJson(value));
  return array;
}

std::string DimName(const v1::ActionChunk& chunk, int i) {
  if (chunk.dim_names_size() == chunk.physical_dims_size()) {
    return chunk.dim_names(i);
  }
  return absl::StrCat("dim", chunk.physical_dims(i));
}

// Writes "actions" and "rows"; a short values array yields only its full
// rows, and a physical dim outside the row is skipped.
void AddActions(const v1::ActionChunk& chunk, json& out) {
  json actions = json::array();
  json rows = json::array();
  const int width = static_cast<int>(chunk.action_dim());
  const int full_rows = width > 0 ? chunk.values_size() / width : 0;
  const int horizon = std::min(static_cast<int>(chunk.horizon()), full_rows);
  for (int r = 0; r < horizon; ++r) {
    const float* row =
        chunk.values().data() + static_cast<ptrdiff_t>(r) * width;
    json named = json::object();
    for (int i = 0; i < chunk.physical_dims_size(); ++i) {
      const int dim = static_cast<int>(chunk.physical_dims(i));
      if (dim < width) named[DimName(chunk, i)] = FloatJson(row[dim]);
    }
    actions.push_back(std::move(named));
    rows.push_back(FloatArray(std::vector<float>(row, row + width)));
  }
  out["actions"] = std::move(actions);
  out["rows"] = std::move(rows);
}

json GcrfJson(const v1::GcrfDiagnostics& gcrf) {
  return {
      {"router_probability", FloatJson(gcrf.router_probability())},
      {"intervened", gcrf.intervened()},
      {"q_mu", FloatJson(gcrf.q_mu())},
      {"q_zero", FloatJson(gcrf.q_zero())},
      {"mu_selected", gcrf.mu_selected()},
      {"correction_inf_norm", FloatJson(gcrf.correction_inf_norm())},
      {"placement", v1::ResidualPlacement_Name(gcrf.placement())},
      {"mode", v1::GcrfMode_Name(gcrf.mode())},
  };
}

json GcJson(const v1::GcDiagnostics& gc) {
  // Confidences of masked slots are computed but meaningless.
  const bool masked = gc.slot_valid_size() == gc.confidence_size();
  double sum = 0;
  int count = 0;
  for (int i = 0; i < gc.confidence_size(); ++i) {
    if (masked && !gc.slot_valid(i)) continue;
    sum += gc.confidence(i);
    ++count;
  }
  json out = {
      {"valid_slots", gc.valid_slots()},
      {"mean_confidence",
       count > 0 ? FloatJson(static_cast<float>(sum / count)) : json(nullptr)}};
  if (gc.tokens_size() > 0) out["tokens"] = gc.tokens();
  if (gc.magnitude_maps_size() > 0) {
    json maps = json::object();
    for (const v1::ViewMagnitudeMap& map : gc.magnitude_maps()) {
      maps[SlotName(map.slot())] = FloatArray(map.values());
    }
    out["magnitude_maps"] = std::move(maps);
  }
  return out;
}

}  // namespace

json ActResponseToJson(const v1::ActResponse& response) {
  json out = {
      {"episode_id", response.episode_id()},
      {"step", response.step()},
      {"seed", response.seed()},
      {"model_fingerprint", response.model_fingerprint()},
      {"next_state_bytes", response.next_state().blob().size()},
  };
  AddActions(response.actions(), out);
  const v1::ServerTiming& timing = response.timing();
  out["timing"] = {{"queue_us", timing.queue_us()},
                   {"preprocess_us", timing.preprocess_us()},
                   {"compute_us", timing.compute_us()},
                   {"total_us", timing.total_us()},
                   {"batch_size", timing.batch_size()}};
  if (response.has_gcrf()) out["gcrf"] = GcrfJson(response.gcrf());
  if (response.has_gc()) out["gc"] = GcJson(response.gc());
  return out;
}

json ModelInfoToJson(const v1::ModelInfo& info) {
  json slots = json::array();
  for (int slot : info.camera_slots()) {
    slots.push_back(SlotName(static_cast<v1::CameraSlot>(slot)));
  }
  json config = json::parse(info.config_json(), nullptr,
                            /*allow_exceptions=*/false);
  if (config.is_discarded()) config = info.config_json();
  return {
      {"config_name", info.config_name()},
      {"fingerprint", info.fingerprint()},
      {"config_json", std::move(config)},
      {"image_size", info.image_size()},
      {"resize_policy", info.resize_policy()},
      {"camera_slots", std::move(slots)},
      {"state_dim", info.state_dim()},
      {"max_instruction_bytes", info.max_instruction_bytes()},
      {"action_horizon", info.action_horizon()},
      {"action_dim", info.action_dim()},
      {"physical_dims", info.physical_dims()},
      {"dim_names", info.dim_names()},
      {"flow_steps", info.flow_steps()},
      {"residual_scale_epsilon", FloatJson(info.residual_scale_epsilon())},
      {"selection_margin", FloatJson(info.selection_margin())},
      {"router_threshold", FloatJson(info.router_threshold())},
  };
}

}  // namespace gcvla::client

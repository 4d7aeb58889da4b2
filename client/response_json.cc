#include "client/response_json.h"

#include <algorithm>
#include <charconv>
#include <cstddef>
#include <cstdlib>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/action_columns.h"
#include "proto/enum_names.h"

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

// A short values array yields only its full rows.
void AddActions(const v1::ActionChunk& chunk,
                const ActResponseJsonOptions& options, json& out) {
  const std::vector<ActionColumn> columns = PhysicalActionColumns(chunk);
  const int width = static_cast<int>(chunk.action_dim());
  const int full_rows = width > 0 ? chunk.values_size() / width : 0;
  const int horizon = std::min(static_cast<int>(chunk.horizon()), full_rows);
  json rows = json::array();
  for (int r = 0; r < horizon; ++r) {
    const float* row =
        chunk.values().data() + static_cast<ptrdiff_t>(r) * width;
    if (options.transport_rows) {
      rows.push_back(FloatArray(std::vector<float>(row, row + width)));
      continue;
    }
    json physical = json::array();
    for (const ActionColumn& column : columns) {
      physical.push_back(FloatJson(row[column.index]));
    }
    rows.push_back(std::move(physical));
  }
  json indices = json::array();
  json names = json::array();
  for (const ActionColumn& column : columns) {
    indices.push_back(column.index);
    names.push_back(column.name);
  }
  out["dim_names"] = std::move(names);
  if (options.transport_rows) {
    out["physical_dims"] = std::move(indices);
    out["rows"] = std::move(rows);
  } else {
    out["actions"] = std::move(rows);
  }
}

json GcrfJson(const v1::GcrfDiagnostics& gcrf) {
  return {
      {"router_probability", FloatJson(gcrf.router_probability())},
      {"router_decision", gcrf.router_decision()},
      {"intervened", gcrf.intervened()},
      {"q_mu", FloatJson(gcrf.q_mu())},
      {"q_zero", FloatJson(gcrf.q_zero())},
      {"mu_selected", gcrf.mu_selected()},
      {"correction_inf_norm", FloatJson(gcrf.correction_inf_norm())},
      {"placement", WireName(gcrf.placement())},
      {"mode", WireName(gcrf.mode())},
  };
}

json RtcJson(const v1::RtcDiagnostics& rtc) {
  return {
      {"applied", rtc.applied()},
      {"executed_steps", rtc.executed_steps()},
      {"delay_steps", rtc.delay_steps()},
      {"prefix_max_abs_error", FloatJson(rtc.prefix_max_abs_error())},
      {"overlap_rms_error", FloatJson(rtc.overlap_rms_error())},
      {"guidance_weight_max", FloatJson(rtc.guidance_weight_max())},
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
      maps[WireName(map.slot())] = FloatArray(map.values());
    }
    out["magnitude_maps"] = std::move(maps);
  }
  return out;
}

}  // namespace

json ActResponseToJson(const v1::ActResponse& response,
                       const ActResponseJsonOptions& options) {
  json out = {
      {"episode_id", response.episode_id()},
      {"step", response.step()},
      {"seed", response.seed()},
      {"model_fingerprint", response.model_fingerprint()},
      {"next_state_bytes", response.next_state().blob().size()},
  };
  AddActions(response.actions(), options, out);
  const v1::ServerTiming& timing = response.timing();
  out["timing"] = {{"queue_us", timing.queue_us()},
                   {"preprocess_us", timing.preprocess_us()},
                   {"compute_us", timing.compute_us()},
                   {"total_us", timing.total_us()},
                   {"batch_size", timing.batch_size()}};
  if (response.has_gcrf()) out["gcrf"] = GcrfJson(response.gcrf());
  if (response.has_gc()) out["gc"] = GcJson(response.gc());
  if (response.has_rtc()) out["rtc"] = RtcJson(response.rtc());
  return out;
}

json ModelInfoToJson(const v1::ModelInfo& info) {
  json slots = json::array();
  for (int slot : info.camera_slots()) {
    slots.push_back(WireName(static_cast<v1::CameraSlot>(slot)));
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

#include "server/response_encoder.h"

#include "server/proto_enums.h"

namespace gcvla {
namespace {

void EncodeActions(const ActResult& result, const ModelConfig& config,
                   v1::ActionChunk* out) {
  out->set_horizon(config.action_horizon);
  out->set_action_dim(config.action_dim);
  out->mutable_values()->Add(result.action_chunk.begin(),
                             result.action_chunk.end());
  for (int dim : config.physical_dims) out->add_physical_dims(dim);
  for (const std::string& name : config.dim_names) out->add_dim_names(name);
}

void EncodeGcSummary(const ActResult& result, v1::GcDiagnostics* out) {
  if (result.gc_slot_valid.size() == kGcSlots) {
    uint32_t valid_slots = 0;
    for (bool valid : result.gc_slot_valid) {
      out->add_slot_valid(valid);
      valid_slots += valid ? 1 : 0;
    }
    out->set_valid_slots(valid_slots);
  }
  if (result.gc_confidence.size() == kGcSlots) {
    out->mutable_confidence()->Add(result.gc_confidence.begin(),
                                   result.gc_confidence.end());
  }
}

void EncodeGcFull(const ActResult& result, const ActInput& input,
                  v1::GcDiagnostics* out) {
  if (result.gc_tokens.size() == kGcSlots) {
    for (int32_t token : result.gc_tokens) out->add_tokens(token);
  }
  if (result.gc_magnitude.size() != kGcSlots) return;
  for (int view = 0; view < kNumViews; ++view) {
    if (!input.view_present[view]) continue;
    v1::ViewMagnitudeMap* map = out->add_magnitude_maps();
    map->set_slot(ToProto(kCameraSlotRows, view));
    const auto first = result.gc_magnitude.begin() + view * kGcSlotsPerView;
    map->mutable_values()->Add(first, first + kGcSlotsPerView);
  }
}

void EncodeGcrf(const ActResult& result, const ActOptions& options,
                v1::GcrfDiagnostics* out) {
  out->set_router_probability(result.router_probability);
  out->set_router_decision(result.router_decision);
  out->set_intervened(result.intervened);
  out->set_q_mu(result.q_mu);
  out->set_q_zero(result.q_zero);
  out->set_mu_selected(result.mu_selected);
  out->set_correction_inf_norm(result.correction_inf_norm);
  out->set_placement(ToProto(kPlacementRows, options.placement));
  out->set_mode(ToProto(kGcrfModeRows, options.gcrf_mode));
}

void EncodeRtc(const ActResult::Rtc& rtc, v1::RtcDiagnostics* out) {
  out->set_applied(rtc.applied);
  out->set_executed_steps(static_cast<uint32_t>(rtc.executed_steps));
  out->set_delay_steps(static_cast<uint32_t>(rtc.delay_steps));
  out->set_prefix_max_abs_error(rtc.prefix_max_abs_error);
  out->set_overlap_rms_error(rtc.overlap_rms_error);
  out->set_guidance_weight_max(rtc.guidance_weight_max);
}

}  // namespace

void EncodeActResponse(const ActResult& result, const DecodedRequest& request,
                       const ModelConfig& config,
                       const std::string& fingerprint,
                       const EpisodeStateCodec& codec, v1::ActResponse* out) {
  // The service may have started filling timing before the model ran.
  const bool had_timing = out->has_timing();
  const v1::ServerTiming timing = out->timing();
  out->Clear();
  if (had_timing) *out->mutable_timing() = timing;

  out->set_episode_id(request.episode_id);
  out->set_step(request.step);
  EncodeActions(result, config, out->mutable_actions());
  if (request.diagnostics != v1::DIAGNOSTICS_LEVEL_NONE) {
    EncodeGcSummary(result, out->mutable_gc());
    EncodeGcrf(result, request.input.options, out->mutable_gcrf());
    EncodeRtc(result.rtc, out->mutable_rtc());
  }
  if (request.diagnostics == v1::DIAGNOSTICS_LEVEL_FULL) {
    EncodeGcFull(result, request.input, out->mutable_gc());
  }
  out->set_model_fingerprint(fingerprint);
  out->mutable_next_state()->set_blob(
      codec.Encode(result.next_history, request.episode_id));
  out->set_seed(request.seed);
}

}  // namespace gcvla

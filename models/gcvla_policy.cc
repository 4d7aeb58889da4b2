#include "models/gcvla_policy.h"

#include "models/act_types.h"

namespace gcvla {
namespace {

torch::Tensor Stat(const std::vector<float>& values) {
  return torch::tensor(values, torch::kFloat32);
}

torch::Tensor RowsEqual(const torch::Tensor& mode, int value) {
  return mode.eq(value);
}

}  // namespace

GcvlaPolicyImpl::GcvlaPolicyImpl(const ModelConfig& config) : config_(config) {
  vlm = register_module("vlm", Vlm(config));
  gc_head = register_module("gc_head", GcHead(config));
  reader = register_module("reader", GeometryReader(config));
  action_expert = register_module("action_expert", ActionExpert(config));
  gcrf = register_module("gcrf", Gcrf(config));
  // Buffers, not parameters: normalization comes from config.json.
  state_mean_ = register_buffer("state_mean", Stat(config.state_mean));
  state_std_ = register_buffer("state_std", Stat(config.state_std));
  action_mean_ = register_buffer("action_mean", Stat(config.action_mean));
  action_std_ = register_buffer("action_std", Stat(config.action_std));
}

torch::Tensor GcvlaPolicyImpl::ReaderSlotMask(
    const torch::Tensor& gc_valid, const torch::Tensor& reader_mode) const {
  const torch::Tensor is_head =
      (at::arange(kGcSlots, gc_valid.options().dtype(torch::kInt64)) <
       kGcSlotsPerView)
          .unsqueeze(0);
  const torch::Tensor head_only =
      RowsEqual(reader_mode, int(ReaderMode::kHeadSlotsOnly)).unsqueeze(1);
  const torch::Tensor wrist_only =
      RowsEqual(reader_mode, int(ReaderMode::kWristSlotsOnly)).unsqueeze(1);
  const torch::Tensor allowed = at::where(
      head_only, is_head,
      at::where(wrist_only, is_head.logical_not(), at::ones_like(is_head)));
  return gc_valid.logical_and(allowed);
}

GcvlaPolicyImpl::Prefix GcvlaPolicyImpl::EncodePrefix(
    const PolicyBatch& batch) {
  c10::InferenceMode inference_mode;
  ++prefix_encodes_;
  const torch::Tensor state = (batch.state - state_mean_) / state_std_;
  VlmOutput vlm_out =
      vlm(batch.images, batch.view_present, batch.text_tokens, state);
  const torch::Tensor reader_enabled =
      RowsEqual(batch.reader_mode, int(ReaderMode::kRemoved)).logical_not();
  ReaderPrefix reader_prefix = reader->Prepare(
      vlm_out.gc_hidden, ReaderSlotMask(vlm_out.gc_valid, batch.reader_mode),
      reader_enabled);
  ActionPrefix action_prefix = action_expert->Prepare(
      vlm_out.hidden, vlm_out.key_bias, state, std::move(reader_prefix));
  return {std::move(vlm_out), std::move(action_prefix)};
}

torch::Tensor GcvlaPolicyImpl::Velocity(
    const torch::Tensor& x, int step, const Prefix& prefix,
    const VelocityOverride& velocity_override) {
  ++velocity_evaluations_;
  const double tau = double(step) / config_.flow_steps;
  if (velocity_override) return velocity_override(x, tau);
  return action_expert->Velocity(x, step, prefix.action, *reader);
}

PolicyOutput GcvlaPolicyImpl::Act(const PolicyBatch& batch,
                                  const VelocityOverride& velocity_override) {
  c10::InferenceMode inference_mode;
  return Integrate(batch, EncodePrefix(batch), velocity_override);
}

PolicyOutput GcvlaPolicyImpl::Integrate(
    const PolicyBatch& batch, const Prefix& prefix,
    const VelocityOverride& velocity_override) {
  c10::InferenceMode inference_mode;
  PolicyOutput out;
  out.gc = gc_head(prefix.vlm.gc_hidden);
  out.gc_valid = prefix.vlm.gc_valid;

  // k = 0: the base velocity feeds both the GCRF context and the first step.
  torch::Tensor x = batch.noise;
  torch::Tensor velocity = Velocity(x, 0, prefix, velocity_override);
  out.gcrf_context = gcrf->Context(velocity, prefix.vlm.gc_hidden,
                                   prefix.vlm.gc_valid, batch.h_flow);
  out.gcrf = gcrf->Decide(out.gcrf_context, batch.exploration, batch.explore);
  out.intervened =
      at::where(RowsEqual(batch.gcrf_mode, int(GcrfMode::kRouter)),
                out.gcrf.router_decision,
                RowsEqual(batch.gcrf_mode, int(GcrfMode::kForcedOn)));
  const auto per_row = [&](ResidualPlacement p) {
    return RowsEqual(batch.placement, int(p))
        .to(x.scalar_type())
        .view({-1, 1, 1});
  };
  // b_t d_t, then how much of it each step adds: delta_tau at every step
  // (ALL_STEPS), all of it at k = 0 (FIRST_STEP_IMPULSE), or all of it
  // after the last step (TERMINAL_IMPULSE); sum over steps is 1 in each.
  const torch::Tensor applied_correction =
      out.gcrf.correction * out.intervened.to(x.scalar_type()).view({-1, 1, 1});
  const double delta_tau = 1.0 / config_.flow_steps;
  const torch::Tensor all_steps = per_row(ResidualPlacement::kAllSteps);
  const torch::Tensor first_step =
      per_row(ResidualPlacement::kFirstStepImpulse);
  const torch::Tensor terminal = per_row(ResidualPlacement::kTerminalImpulse);
  for (int k = 0; k < config_.flow_steps; ++k) {
    if (k > 0) velocity = Velocity(x, k, prefix, velocity_override);
    const torch::Tensor weight =
        k == 0 ? delta_tau * all_steps + first_step : delta_tau * all_steps;
    x = x + delta_tau * velocity + weight * applied_correction;
  }
  x = x + terminal * applied_correction;

  out.final_x = x;
  out.action_chunk = (x * action_std_ + action_mean_) * gcrf->physical_mask;
  out.next_h_flow = gcrf->NextFlowHistory(x, applied_correction);
  return out;
}

}  // namespace gcvla

#include "models/gcvla_policy.h"

#include <torch/csrc/autograd/autograd.h>

#include <initializer_list>
#include <limits>

#include "models/act_types.h"
#include "models/rtc.h"

namespace gcvla {
namespace {

torch::Tensor Stat(const std::vector<float>& values) {
  return torch::tensor(values, torch::kFloat32);
}

torch::Tensor RowsEqual(const torch::Tensor& mode, int value) {
  return mode.eq(value);
}

// Whether any row runs one of `modes`: one host-side test per batch.
bool AnyRtcRow(const PolicyBatch& batch, std::initializer_list<RtcMode> modes) {
  const torch::Tensor& mode = batch.rtc.mode;
  if (!mode.defined()) return false;
  torch::Tensor any = at::zeros_like(mode, mode.options().dtype(torch::kBool));
  for (RtcMode m : modes) any = any.logical_or(RowsEqual(mode, int(m)));
  return any.any().item<bool>();
}

bool HasGuidedRows(const PolicyBatch& batch) {
  return AnyRtcRow(batch, {RtcMode::kGuided, RtcMode::kGuidedHard});
}

// The tokens PREFIX rows hold clean at Y (B, H_A) bool; undefined when the
// batch has no PREFIX row.
torch::Tensor CleanTokens(const PolicyBatch& batch) {
  if (!AnyRtcRow(batch, {RtcMode::kPrefix})) return torch::Tensor();
  return batch.rtc.prefix.logical_and(
      RowsEqual(batch.rtc.mode, int(RtcMode::kPrefix)).unsqueeze(1));
}

// The guided rows (int64 indices) when they are at most half of a batch
// and no velocity override stands in: those rows are then recorded as a
// batch of their own, and the others run the unrecorded path, so that a
// few guided rows do not make their batch mates pay for the backward (one
// extra unrecorded pass of the guided rows instead). Undefined: every row
// is recorded together, or none.
torch::Tensor RowsRecordedApart(const PolicyBatch& batch, bool overridden) {
  if (overridden) return torch::Tensor();
  const torch::Tensor& mode = batch.rtc.mode;
  const torch::Tensor rows =
      RowsEqual(mode, int(RtcMode::kGuided))
          .logical_or(RowsEqual(mode, int(RtcMode::kGuidedHard)))
          .nonzero()
          .view({-1});
  return rows.size(0) * 2 <= mode.size(0) ? rows : torch::Tensor();
}

RtcBatch SelectRtcRows(const RtcBatch& rtc, const torch::Tensor& rows) {
  RtcBatch out;
  out.mode = rtc.mode.index_select(0, rows);
  out.target = rtc.target.index_select(0, rows);
  out.weight = rtc.weight.index_select(0, rows);
  out.prefix = rtc.prefix.index_select(0, rows);
  out.overlap = rtc.overlap.index_select(0, rows);
  out.max_guidance_weight = rtc.max_guidance_weight.index_select(0, rows);
  return out;
}

// (B, 1, 1): 1 on the rows whose residual placement is `placement`.
torch::Tensor PlacementRows(const PolicyBatch& batch,
                            ResidualPlacement placement,
                            torch::ScalarType type) {
  return RowsEqual(batch.placement, int(placement)).to(type).view({-1, 1, 1});
}

// x with its clean tokens (if any) set to the target Y.
torch::Tensor HoldClean(const torch::Tensor& x, const torch::Tensor& clean,
                        const torch::Tensor& target) {
  if (!clean.defined()) return x;
  return at::where(clean.unsqueeze(2), target, x);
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
  // Weights are constants; autograd, where it runs, differentiates x alone.
  for (torch::Tensor& parameter : parameters()) {
    parameter.set_requires_grad(false);
  }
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
  // With a GUIDED row, ordinary tensors (inference tensors cannot be saved
  // for the steps' backward), still without a graph: the prefix K/V, the
  // reader pooling and the GC states are constants of the guidance.
  c10::InferenceMode inference_mode(!HasGuidedRows(batch));
  torch::NoGradGuard no_grad;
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
      vlm_out.hidden, vlm_out.key_bias, state, std::move(reader_prefix),
      /*clean_tokens=*/AnyRtcRow(batch, {RtcMode::kPrefix}));
  return {std::move(vlm_out), std::move(action_prefix)};
}

torch::Tensor GcvlaPolicyImpl::Velocity(
    const torch::Tensor& x, int step, const Prefix& prefix,
    const torch::Tensor& clean_tokens,
    const VelocityOverride& velocity_override) {
  ++velocity_evaluations_;
  const double tau = double(step) / config_.flow_steps;
  if (velocity_override) return velocity_override(x, tau);
  return action_expert->Velocity(x, step, prefix.action, *reader, clean_tokens);
}

PolicyOutput GcvlaPolicyImpl::Act(const PolicyBatch& batch,
                                  const VelocityOverride& velocity_override) {
  return Integrate(batch, EncodePrefix(batch), velocity_override);
}

torch::Tensor GcvlaPolicyImpl::GuidanceGradient(const torch::Tensor& x,
                                                const torch::Tensor& velocity,
                                                double tau,
                                                const RtcBatch& rtc) const {
  torch::AutoGradMode grad_mode(true);
  const torch::Tensor x_hat = x + (1.0 - tau) * velocity;
  torch::Tensor error;
  {
    torch::NoGradGuard no_grad;  // e is a constant of the product
    error =
        rtc.weight.unsqueeze(2) * gcrf->physical_mask * (rtc.target - x_hat);
  }
  // The backward of sum_b e_b . x_hat_b: rows share no term, so each gets
  // its own g; rows with W = 0 get exactly 0.
  return torch::autograd::grad({x_hat}, {x}, {error})[0];
}

RtcOutput GcvlaPolicyImpl::RtcDiagnostics(
    const PolicyBatch& batch, const torch::Tensor& action_chunk,
    const torch::Tensor& guidance_weight_max) const {
  const RtcBatch& rtc = batch.rtc;
  RtcOutput out;
  out.applied = RowsEqual(rtc.mode, int(RtcMode::kOff)).logical_not();
  out.guidance_weight_max =
      guidance_weight_max.defined()
          ? guidance_weight_max
          : at::zeros(rtc.mode.sizes(), action_chunk.options());
  if (!out.applied.any().item<bool>()) {
    out.prefix_max_abs_error = at::zeros_like(out.guidance_weight_max);
    out.overlap_rms_error = at::zeros_like(out.guidance_weight_max);
    return out;
  }
  // In the response's units: Y un-normalized as the chunk is.
  const torch::Tensor target_actions =
      (rtc.target * action_std_ + action_mean_) * gcrf->physical_mask;
  const torch::Tensor error = (action_chunk - target_actions).abs();
  const torch::Tensor prefix = rtc.prefix.to(error.scalar_type()).unsqueeze(2);
  out.prefix_max_abs_error = (error * prefix).flatten(1).amax(1);
  const torch::Tensor overlap = rtc.overlap.to(error.scalar_type());
  const torch::Tensor squares =
      (error.square() * overlap.unsqueeze(2)).flatten(1).sum(1);
  const double dims = double(config_.physical_dims.size());
  out.overlap_rms_error =
      (squares / (overlap.sum(1) * dims).clamp_min(1.0)).sqrt();
  return out;
}

torch::Tensor GcvlaPolicyImpl::DecideResidual(const PolicyBatch& batch,
                                              const Prefix& prefix,
                                              const torch::Tensor& velocity,
                                              PolicyOutput* out) {
  out->gcrf_context = gcrf->Context(velocity.detach(), prefix.vlm.gc_hidden,
                                    prefix.vlm.gc_valid, batch.h_flow);
  out->gcrf = gcrf->Decide(out->gcrf_context, batch.exploration, batch.explore);
  out->intervened =
      at::where(RowsEqual(batch.gcrf_mode, int(GcrfMode::kRouter)),
                out->gcrf.router_decision,
                RowsEqual(batch.gcrf_mode, int(GcrfMode::kForcedOn)));
  // b_t d_t: what the placements add of it.
  return out->gcrf.correction *
         out->intervened.to(velocity.scalar_type()).view({-1, 1, 1});
}

torch::Tensor GcvlaPolicyImpl::GuidanceTerm(int step, const torch::Tensor& x,
                                            const torch::Tensor& velocity,
                                            const torch::Tensor& residual,
                                            const RtcBatch& rtc,
                                            torch::Tensor* weight_max) const {
  const double tau = double(step) / config_.flow_steps;
  torch::Tensor full_velocity;  // the one this step integrates
  {
    torch::AutoGradMode grad_mode(true);
    full_velocity = velocity + residual;
  }
  const torch::Tensor g = GuidanceGradient(x, full_velocity, tau, rtc);
  // min(beta, (1 - tau) / (tau r^2)) per row; beta is 0 on unguided rows.
  const torch::Tensor w = rtc.max_guidance_weight.clamp_max(
      RtcGuidanceWeight(tau, std::numeric_limits<double>::infinity()));
  *weight_max = weight_max->defined() ? at::maximum(*weight_max, w) : w;
  return (w * (1.0 / config_.flow_steps)).view({-1, 1, 1}) * g;
}

void GcvlaPolicyImpl::Finish(const PolicyBatch& batch, const torch::Tensor& x,
                             const torch::Tensor& applied_correction,
                             const torch::Tensor& weight_max,
                             PolicyOutput* out) {
  out->final_x = x;
  out->action_chunk = (x * action_std_ + action_mean_) * gcrf->physical_mask;
  out->next_h_flow = gcrf->NextFlowHistory(x, applied_correction);
  const std::vector<int64_t> physical(config_.physical_dims.begin(),
                                      config_.physical_dims.end());
  out->next_previous_chunk =
      x.index_select(2, torch::tensor(physical).to(x.device()));
  out->rtc = RtcDiagnostics(batch, out->action_chunk, weight_max);
}

PolicyOutput GcvlaPolicyImpl::Integrate(
    const PolicyBatch& batch, const Prefix& prefix,
    const VelocityOverride& velocity_override) {
  // Only a batch with a GUIDED row records autograd, and only around each
  // step's velocity; the rest runs as without RTC.
  const bool guided = HasGuidedRows(batch);
  c10::InferenceMode inference_mode(!guided);
  torch::NoGradGuard no_grad;
  PolicyOutput out;
  out.gc = gc_head(prefix.vlm.gc_hidden);
  out.gc_valid = prefix.vlm.gc_valid;

  const torch::Tensor clean = CleanTokens(batch);
  const torch::Tensor& target = batch.rtc.target;
  // Recorded apart (RowsRecordedApart): those rows' prefix and RTC inputs.
  const torch::Tensor apart =
      guided ? RowsRecordedApart(batch, bool(velocity_override))
             : torch::Tensor();
  RecordedRows recorded;
  if (apart.defined()) {
    recorded.action = SelectPrefixRows(prefix.action, apart);
    recorded.rtc = SelectRtcRows(batch.rtc, apart);
    if (clean.defined()) recorded.clean = clean.index_select(0, apart);
  }
  // Guided, x must be an ordinary tensor to become a leaf of the graph.
  torch::Tensor x =
      HoldClean(guided ? batch.noise.clone() : batch.noise, clean, target);
  torch::Tensor x_leaf;             // x (or its rows apart) as recorded
  torch::Tensor recorded_velocity;  // their velocity, rows apart only
  const auto velocity_at = [&](int k) {
    if (!guided) return Velocity(x, k, prefix, clean, velocity_override);
    if (apart.defined()) {
      torch::Tensor v = Velocity(x, k, prefix, clean, velocity_override);
      torch::AutoGradMode grad_mode(true);
      x_leaf = x.index_select(0, apart).detach().requires_grad_(true);
      recorded_rows_ += x_leaf.size(0);
      recorded_velocity = action_expert->Velocity(x_leaf, k, recorded.action,
                                                  *reader, recorded.clean);
      return v;
    }
    torch::AutoGradMode grad_mode(true);
    x_leaf = x.detach().requires_grad_(true);
    recorded_rows_ += x_leaf.size(0);
    return Velocity(x_leaf, k, prefix, clean, velocity_override);
  };
  // k = 0: the base velocity feeds both the GCRF context and the first step.
  torch::Tensor velocity = velocity_at(0);
  const torch::Tensor applied_correction =
      DecideResidual(batch, prefix, velocity, &out);
  const auto per_row = [&](ResidualPlacement p) {
    return PlacementRows(batch, p, x.scalar_type());
  };
  // How much of b_t d_t each step adds: delta_tau at every step
  // (ALL_STEPS), all of it at k = 0 (FIRST_STEP_IMPULSE), or all of it
  // after the last step (TERMINAL_IMPULSE); sum over steps is 1 in each.
  const double delta_tau = 1.0 / config_.flow_steps;
  const torch::Tensor all_steps = per_row(ResidualPlacement::kAllSteps);
  const torch::Tensor first_step =
      per_row(ResidualPlacement::kFirstStepImpulse);
  const torch::Tensor terminal = per_row(ResidualPlacement::kTerminalImpulse);
  torch::Tensor weight_max;  // the largest w(tau) per row, on guided batches
  for (int k = 0; k < config_.flow_steps; ++k) {
    if (k > 0) velocity = velocity_at(k);
    const torch::Tensor weight =
        k == 0 ? delta_tau * all_steps + first_step : delta_tau * all_steps;
    torch::Tensor guidance;  // delta_tau w g
    if (guided) {
      // The step's full velocity adds b_t d_t at rate weight / delta_tau.
      const torch::Tensor rate =
          k == 0 ? all_steps + first_step * double(config_.flow_steps)
                 : all_steps;
      guidance =
          apart.defined()
              ? RecordedApartGuidance(k, x_leaf, recorded_velocity,
                                      rate * applied_correction, apart,
                                      recorded.rtc, x, &weight_max)
              : GuidanceTerm(k, x_leaf, velocity, rate * applied_correction,
                             batch.rtc, &weight_max);
    }
    x = x + delta_tau * velocity + weight * applied_correction;
    if (guided) x = x + guidance;
    x = HoldClean(x, clean, target);
  }
  x = HoldClean(x + terminal * applied_correction, clean, target);

  Finish(batch, x, applied_correction, weight_max, &out);
  return out;
}

torch::Tensor GcvlaPolicyImpl::RecordedApartGuidance(
    int step, const torch::Tensor& x_leaf, const torch::Tensor& velocity,
    const torch::Tensor& residual, const torch::Tensor& rows,
    const RtcBatch& rtc, const torch::Tensor& x,
    torch::Tensor* weight_max) const {
  torch::Tensor rows_weight_max;  // over the rows apart
  const torch::Tensor g =
      GuidanceTerm(step, x_leaf, velocity, residual.index_select(0, rows), rtc,
                   &rows_weight_max);
  // The other rows have beta = 0, so w = 0 there, as GuidanceTerm gives.
  const torch::Tensor w = at::zeros({x.size(0)}, rows_weight_max.options())
                              .index_copy_(0, rows, rows_weight_max);
  *weight_max = weight_max->defined() ? at::maximum(*weight_max, w) : w;
  return at::zeros_like(x).index_copy_(0, rows, g);
}

void SetMatmulPrecision(Precision precision, GcvlaPolicyImpl& policy) {
  if (precision == Precision::kFp32) return;
  HoldLinearWeightsInBf16(*policy.vlm);
  HoldLinearWeightsInBf16(*policy.reader);
  HoldLinearWeightsInBf16(*policy.action_expert);
  FuseAttentionProjections(policy);
}

}  // namespace gcvla

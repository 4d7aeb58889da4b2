#include "models/gcrf.h"

namespace gcvla {

GcrfImpl::GcrfImpl(const ModelConfig& config) : config_(config) {
  const int64_t part = config.gcrf_context_part_dim;
  const int64_t context = config.gcrf_context_dim();
  const int64_t hidden = config.gcrf_hidden_dim;
  const int64_t latent = int64_t{config.action_horizon} * config.action_dim;
  base_proj = register_module("base_proj", Linear(config.action_dim, part));
  gc_proj = register_module("gc_proj", Linear(config.vlm_hidden_dim, part));
  flow_proj = register_module("flow_proj", Linear(2 * config.action_dim, part));
  router = register_module("router", Mlp(context, hidden, 1));
  residual = register_module("residual", Mlp(context, hidden, latent));
  value = register_module("value", Mlp(context + latent, hidden, 1));
  torch::Tensor mask = torch::zeros({config.action_dim});
  for (int dim : config.physical_dims) mask[dim] = 1.0f;
  // A buffer, not a parameter: it comes from config.json, not the weights.
  physical_mask = register_buffer("physical_mask", mask);
}

torch::Tensor GcrfImpl::Context(const torch::Tensor& base_velocity,
                                const torch::Tensor& gc_hidden,
                                const torch::Tensor& gc_valid,
                                const torch::Tensor& h_flow) {
  const torch::Tensor v_base_bar = (base_velocity * physical_mask).mean(1);
  const torch::Tensor valid = gc_valid.to(gc_hidden.scalar_type()).unsqueeze(2);
  const torch::Tensor pooled_gc =
      (gc_hidden * valid).sum(1) / valid.sum(1).clamp_min(1.0);
  return at::cat({base_proj(v_base_bar), gc_proj(pooled_gc), h_flow}, 1);
}

torch::Tensor GcrfImpl::Value(const torch::Tensor& context,
                              const torch::Tensor& z) {
  return value(at::cat({context, z}, 1)).squeeze(1);
}

GcrfDecision GcrfImpl::Decide(const torch::Tensor& context,
                              const torch::Tensor& exploration,
                              const torch::Tensor& explore) {
  GcrfDecision out;
  out.router_probability = router(context).squeeze(1).sigmoid();
  out.router_decision = out.router_probability.ge(config_.router_threshold);
  const torch::Tensor mu = residual(context);
  out.q_mu = Value(context, mu);
  out.q_zero = Value(context, at::zeros_like(mu));
  out.mu_selected = out.q_mu.gt(out.q_zero + config_.selection_margin);
  const torch::Tensor selected =
      at::where(out.mu_selected.unsqueeze(1), mu, at::zeros_like(mu));
  const torch::Tensor z =
      at::where(explore.unsqueeze(1), mu + exploration, selected);
  out.mu = mu;
  out.latent = z;
  out.correction = (config_.residual_scale_epsilon * z.tanh())
                       .view({-1, config_.action_horizon, config_.action_dim}) *
                   physical_mask;
  return out;
}

torch::Tensor GcrfImpl::NextFlowHistory(
    const torch::Tensor& final_x, const torch::Tensor& applied_correction) {
  return flow_proj(at::cat(
      {(final_x * physical_mask).mean(1), applied_correction.mean(1)}, 1));
}

}  // namespace gcvla

// Gcrf: the frozen Geometry-Conditioned Residual Flow stage. From the context
//   c_t = [v_base_bar; g_GC; h_flow] (3 x 32 = 96)
// it computes the router probability and decision b_t, the residual latent
// mu_theta(c), the value head Q_omega(c, z) at z = mu and z = 0, the
// selection z = mu iff Q(c, mu) > Q(c, 0) + m, and the bounded correction
// d_t = epsilon * tanh(z) on the physical dims. It also produces the next
// replan's h_flow. Thread-safety: read-only forward.
#ifndef GCVLA_MODELS_GCRF_H_
#define GCVLA_MODELS_GCRF_H_

#include "models/model_config.h"
#include "models/nn/attention.h"

namespace gcvla {

struct GcrfDecision {
  torch::Tensor router_probability;  // (B)
  torch::Tensor router_decision;     // (B) bool: b_t before the mode override
  torch::Tensor q_mu;                // (B) Q(c, mu)
  torch::Tensor q_zero;              // (B) Q(c, 0)
  torch::Tensor mu_selected;         // (B) bool: Q(c, mu) > Q(c, 0) + m
  torch::Tensor mu;                  // (B, L): mu_theta(c), L = H_A * A
  torch::Tensor latent;              // (B, L): z behind d_t
  torch::Tensor correction;          // (B, H_A, action_dim): d_t
};

class GcrfImpl : public torch::nn::Module {
 public:
  explicit GcrfImpl(const ModelConfig& config);

  // base_velocity: the k = 0 base velocity (B, H_A, A); gc_hidden/gc_valid:
  // the VLM's GC states and m_GC; h_flow: (B, 32), zeros at step 0.
  torch::Tensor Context(const torch::Tensor& base_velocity,
                        const torch::Tensor& gc_hidden,
                        const torch::Tensor& gc_valid,
                        const torch::Tensor& h_flow);
  // z is mu where mu is selected, else 0; but mu + exploration on the rows
  // where `explore` (B, bool) is set (Stage-4 collection; exploration is
  // (B, L), sigma * eps).
  GcrfDecision Decide(const torch::Tensor& context,
                      const torch::Tensor& exploration,
                      const torch::Tensor& explore);
  // h_flow for the next replan, from this replan's normalized chunk x_N and
  // the correction actually applied (b_t * d_t).
  torch::Tensor NextFlowHistory(const torch::Tensor& final_x,
                                const torch::Tensor& applied_correction);

  Linear base_proj{nullptr}, gc_proj{nullptr}, flow_proj{nullptr};
  Mlp router{nullptr}, residual{nullptr}, value{nullptr};
  torch::Tensor physical_mask;  // buffer (A): 1 on physical dims

 private:
  torch::Tensor Value(const torch::Tensor& context, const torch::Tensor& z);
  ModelConfig config_;
};
TORCH_MODULE(Gcrf);

}  // namespace gcvla

#endif  // GCVLA_MODELS_GCRF_H_

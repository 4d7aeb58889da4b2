// GcvlaPolicy: the whole GC-VLA + GCRF network as one torch::nn::Module
// whose parameter names are the package's tensor names (vlm.*, gc_head.*,
// reader.*, action_expert.*, gcrf.*), and the per-replan computation on
// batched tensors: encode the prefix once, integrate the flow N steps with
// the GCRF correction, report diagnostics. Thread-safety: Act() is
// read-only on the weights and may run on several threads at once; the call
// counters are atomic.
#ifndef GCVLA_MODELS_GCVLA_POLICY_H_
#define GCVLA_MODELS_GCVLA_POLICY_H_

#include <atomic>
#include <functional>

#include "models/action_expert.h"
#include "models/gc_head.h"
#include "models/gcrf.h"
#include "models/geometry_reader.h"
#include "models/model_config.h"
#include "models/vlm.h"

namespace gcvla {

// One batch on the policy's device. Per-row options are int64 tensors
// holding the enum values of act_types.h.
struct PolicyBatch {
  torch::Tensor images;        // (B, 3, 3, S, S) float in [-1, 1]
  torch::Tensor view_present;  // (B, 3) bool
  torch::Tensor text_tokens;   // (B, T) int64
  torch::Tensor state;         // (B, state_dim) raw (un-normalized)
  torch::Tensor h_flow;        // (B, 32): zeros at episode start
  torch::Tensor noise;         // (B, H_A, A): x_0
  torch::Tensor gcrf_mode;     // (B) GcrfMode
  torch::Tensor placement;     // (B) ResidualPlacement
  torch::Tensor reader_mode;   // (B) ReaderMode
  // Stage-4 collection: latent_sigma * eps per row (B, H_A * A), and
  // whether the row samples its latent (B) bool (act_types.h).
  torch::Tensor exploration;
  torch::Tensor explore;
};

struct PolicyOutput {
  torch::Tensor action_chunk;  // (B, H_A, A) un-normalized, masked
  torch::Tensor final_x;       // (B, H_A, A) x_N, normalized space
  GcPrediction gc;
  torch::Tensor gc_valid;      // (B, 300) bool
  torch::Tensor gcrf_context;  // (B, gcrf_context_dim): c_t
  GcrfDecision gcrf;
  torch::Tensor intervened;   // (B) bool: b_t after the row's GCRF mode
  torch::Tensor next_h_flow;  // (B, 32)
};

// Replaces v_base in tests (an analytic field); x is (B, H_A, A).
using VelocityOverride =
    std::function<torch::Tensor(const torch::Tensor& x, double tau)>;

class GcvlaPolicyImpl : public torch::nn::Module {
 public:
  explicit GcvlaPolicyImpl(const ModelConfig& config);

  // What all N velocity evaluations of one replan share: the VLM states,
  // cross-attention keys/values, reader pooling and state conditioning.
  struct Prefix {
    VlmOutput vlm;
    ActionPrefix action;
  };

  // EncodePrefix then Integrate, under InferenceMode. With
  // `velocity_override` set, it stands in for the ActionExpert at every one
  // of the N steps.
  PolicyOutput Act(const PolicyBatch& batch,
                   const VelocityOverride& velocity_override = nullptr);
  // The two halves of Act, public so benchmarks can time them apart.
  Prefix EncodePrefix(const PolicyBatch& batch);
  PolicyOutput Integrate(const PolicyBatch& batch, const Prefix& prefix,
                         const VelocityOverride& velocity_override = nullptr);

  const ModelConfig& config() const { return config_; }
  int64_t prefix_encodes() const { return prefix_encodes_; }
  int64_t velocity_evaluations() const { return velocity_evaluations_; }

  Vlm vlm{nullptr};
  GcHead gc_head{nullptr};
  GeometryReader reader{nullptr};
  ActionExpert action_expert{nullptr};
  Gcrf gcrf{nullptr};

 private:
  torch::Tensor Velocity(const torch::Tensor& x, int step, const Prefix& prefix,
                         const VelocityOverride& velocity_override);
  torch::Tensor ReaderSlotMask(const torch::Tensor& gc_valid,
                               const torch::Tensor& reader_mode) const;

  ModelConfig config_;
  torch::Tensor state_mean_, state_std_, action_mean_, action_std_;
  std::atomic<int64_t> prefix_encodes_{0};
  std::atomic<int64_t> velocity_evaluations_{0};
};
TORCH_MODULE(GcvlaPolicy);

}  // namespace gcvla

#endif  // GCVLA_MODELS_GCVLA_POLICY_H_

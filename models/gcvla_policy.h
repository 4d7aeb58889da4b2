// GcvlaPolicy: the whole GC-VLA + GCRF network as one torch::nn::Module
// whose parameter names are the package's tensor names (vlm.*, gc_head.*,
// reader.*, action_expert.*, gcrf.*), and the per-replan computation on
// batched tensors: encode the prefix once, integrate the flow N steps with
// the GCRF correction and per-row real-time chunking, report diagnostics.
// Parameters never require grad: only a batch with a GUIDED row records
// autograd, for x alone. Thread-safety: Act() is read-only on the weights
// and may run on several threads at once; the call counters are atomic.
#ifndef GCVLA_MODELS_GCVLA_POLICY_H_
#define GCVLA_MODELS_GCVLA_POLICY_H_

#include <atomic>
#include <functional>

#include "models/action_expert.h"
#include "models/gc_head.h"
#include "models/gcrf.h"
#include "models/geometry_reader.h"
#include "models/model_config.h"
#include "models/precision.h"
#include "models/vlm.h"

namespace gcvla {

// Real-time chunking per row, as BuildPolicyBatch resolved it (H = H_A,
// s and d the row's executed and delay steps).
struct RtcBatch {
  torch::Tensor mode;  // (B) RtcMode applied: kOff where RTC is off or the
                       // row has no previous chunk (an episode's first step)
  // Y, normalized: the previous chunk's action s + i at token i < H - s, on
  // the physical dims; 0 elsewhere. (B, H_A, A)
  torch::Tensor target;
  torch::Tensor weight;   // (B, H_A) W_i on GUIDED(_HARD) rows, else 0
  torch::Tensor prefix;   // (B, H_A) bool: i < d on applied rows
  torch::Tensor overlap;  // (B, H_A) bool: d <= i < H - s on applied rows
  torch::Tensor max_guidance_weight;  // (B) beta on GUIDED(_HARD) rows, else 0
};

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
  RtcBatch rtc;
};

// RtcDiagnostics per row (zeros where RTC was not applied).
struct RtcOutput {
  torch::Tensor applied;  // (B) bool
  // max over i < d, physical dims, of |action_chunk - Y| in action units
  torch::Tensor prefix_max_abs_error;  // (B)
  torch::Tensor overlap_rms_error;     // (B): the RMS over d <= i < H - s
  torch::Tensor guidance_weight_max;   // (B): the largest w(tau) used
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
  // (B, H_A, P): x_N on the physical dims, the next step's previous chunk
  torch::Tensor next_previous_chunk;
  RtcOutput rtc;
};

// Replaces v_base in tests (an analytic field); x is (B, H_A, A). In a batch
// with a GUIDED row, x requires grad and the guidance differentiates what
// the override returns (built from torch ops on x, it has a Jacobian). It is
// given the step's tau for every token, PREFIX rows' clean ones too (an
// elementwise field cannot tell, and they are held at Y anyway).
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

  // EncodePrefix then Integrate. With `velocity_override` set, it stands in
  // for the ActionExpert at every one of the N steps.
  PolicyOutput Act(const PolicyBatch& batch,
                   const VelocityOverride& velocity_override = nullptr);
  // The two halves of Act, public so benchmarks can time them apart. Each
  // runs under InferenceMode, except in a batch with a GUIDED row:
  // EncodePrefix then runs under NoGradGuard (an inference tensor cannot be
  // saved for backward) and Integrate records each step's velocity for one
  // vector-Jacobian product.
  Prefix EncodePrefix(const PolicyBatch& batch);
  PolicyOutput Integrate(const PolicyBatch& batch, const Prefix& prefix,
                         const VelocityOverride& velocity_override = nullptr);

  const ModelConfig& config() const { return config_; }
  int64_t prefix_encodes() const { return prefix_encodes_; }
  int64_t velocity_evaluations() const { return velocity_evaluations_; }
  // Rows whose velocity was recorded for a guidance backward, summed over
  // the flow steps (B per step when recorded together, the guided rows
  // only when they are recorded apart).
  int64_t recorded_rows() const { return recorded_rows_; }

  Vlm vlm{nullptr};
  GcHead gc_head{nullptr};
  GeometryReader reader{nullptr};
  ActionExpert action_expert{nullptr};
  Gcrf gcrf{nullptr};

 private:
  // v_base at step k; `clean_tokens` (B, H_A) bool, or undefined: tokens
  // at flow time 1 instead of k / N (PREFIX rows).
  torch::Tensor Velocity(const torch::Tensor& x, int step, const Prefix& prefix,
                         const torch::Tensor& clean_tokens,
                         const VelocityOverride& velocity_override);
  // The GCRF context and decision from the k = 0 velocity, into `out`;
  // returns b_t d_t (B, H_A, A).
  torch::Tensor DecideResidual(const PolicyBatch& batch, const Prefix& prefix,
                               const torch::Tensor& velocity,
                               PolicyOutput* out);
  // delta_tau w(tau) g of step `step` for every row, x the recorded x and
  // velocity + residual the step's full velocity; keeps *weight_max the
  // largest w per row.
  // What Integrate records apart when few rows are guided.
  struct RecordedRows {
    ActionPrefix action;
    RtcBatch rtc;
    torch::Tensor clean;  // their clean tokens; undefined: none
  };
  // GuidanceTerm on the rows `rows` recorded apart (x_leaf, velocity and
  // rtc of those rows; residual of the whole batch), scattered into the
  // whole batch's shape (zero on the other rows); weight_max as there.
  torch::Tensor RecordedApartGuidance(int step, const torch::Tensor& x_leaf,
                                      const torch::Tensor& velocity,
                                      const torch::Tensor& residual,
                                      const torch::Tensor& rows,
                                      const RtcBatch& rtc,
                                      const torch::Tensor& x,
                                      torch::Tensor* weight_max) const;
  torch::Tensor GuidanceTerm(int step, const torch::Tensor& x,
                             const torch::Tensor& velocity,
                             const torch::Tensor& residual, const RtcBatch& rtc,
                             torch::Tensor* weight_max) const;
  // g = e^T dx_hat/dx for every row by one vector-Jacobian product, with
  // x_hat = x + (1 - tau) v and e = W (Y - x_hat) on the physical dims;
  // `velocity` is the full velocity of the step, recorded from `x`.
  torch::Tensor GuidanceGradient(const torch::Tensor& x,
                                 const torch::Tensor& velocity, double tau,
                                 const RtcBatch& rtc) const;
  // The outputs from x_N: chunk, h_flow, previous chunk, RTC diagnostics.
  void Finish(const PolicyBatch& batch, const torch::Tensor& x,
              const torch::Tensor& applied_correction,
              const torch::Tensor& weight_max, PolicyOutput* out);
  RtcOutput RtcDiagnostics(const PolicyBatch& batch,
                           const torch::Tensor& action_chunk,
                           const torch::Tensor& guidance_weight_max) const;
  torch::Tensor ReaderSlotMask(const torch::Tensor& gc_valid,
                               const torch::Tensor& reader_mode) const;

  ModelConfig config_;
  torch::Tensor state_mean_, state_std_, action_mean_, action_std_;
  std::atomic<int64_t> prefix_encodes_{0};
  std::atomic<int64_t> velocity_evaluations_{0};
  std::atomic<int64_t> recorded_rows_{0};
};
TORCH_MODULE(GcvlaPolicy);

// Precision::kBf16 holds the Linear weights of the VLM, the geometry reader
// and the action expert in bf16 (models/nn/linear.h) and re-fuses their
// attention projections; the GC head (its argmax picks the tokens), the
// GCRF (router, residual, value heads, context projections), embeddings,
// the patch convolution, LayerNorms and biases stay fp32. kFp32 changes
// nothing. Call once at load, after Module::to, before any Act.
void SetMatmulPrecision(Precision precision, GcvlaPolicyImpl& policy);

}  // namespace gcvla

#endif  // GCVLA_MODELS_GCVLA_POLICY_H_

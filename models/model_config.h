// ModelConfig: the architecture, layout and constants of one GC-VLA package,
// parsed from its config.json. Plain data, torch-free, so server/ and
// scheduler/ can read it without pulling in libtorch.
// Thread-safety: immutable after ModelConfig::FromJson returns; share freely.
#ifndef GCVLA_MODELS_MODEL_CONFIG_H_
#define GCVLA_MODELS_MODEL_CONFIG_H_

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace gcvla {

// The three fixed camera slots; a missing view keeps its slot (masked).
inline constexpr int kNumViews = 3;
inline constexpr std::array<const char*, kNumViews> kViewNames = {
    "head", "wrist_left", "wrist_right"};
// Each view's GC tokens live on a 10x10 grid: 300 GC slots in all.
inline constexpr int kGcGrid = 10;
inline constexpr int kGcSlotsPerView = kGcGrid * kGcGrid;
inline constexpr int kGcSlots = kNumViews * kGcSlotsPerView;
// Byte-level text vocabulary: 256 byte ids, then BOS, EOS, PAD.
inline constexpr int kTextBos = 256;
inline constexpr int kTextEos = 257;
inline constexpr int kTextPad = 258;
inline constexpr int kTextVocab = 259;

enum class ResizePolicy { kStretch, kLetterbox };

// The choices the paper leaves open, which config.json states in its
// "conventions" section so that a package trained under another choice is
// refused at load instead of served wrong. Each enum lists what this server
// implements (one value each today); the JSON names are in model_config.cc
// and docs/ARCHITECTURE.md ("The paper's open points") explains each.
//
// conventions.flow_time = "noise_at_0_data_at_1": x_0 ~ N(0, I) sits at
// tau = 0, step k evaluates the velocity at tau_k = k / N, and the data end,
// the normalized action chunk x_N, is at tau = 1 (GcvlaPolicyImpl::Integrate).
enum class FlowTimeConvention { kNoiseAt0DataAt1 };
// conventions.v_base_bar = "mean_masked_k0_velocity": v_base_bar is the mean
// over the H_A rows of the k = 0 base velocity with non-physical dims zeroed,
// before base_proj (GcrfImpl::Context).
enum class BaseVelocityConvention { kMeanMaskedK0Velocity };
// conventions.h_flow = "projected_mean_masked_x_N_and_mean_b_d": the next
// replan's h_flow is flow_proj([row mean of the masked, normalized x_N;
// row mean of b_t * d_t]), zeros at an episode's first replan
// (GcrfImpl::NextFlowHistory).
enum class FlowHistoryConvention { kProjectedMeanMaskedXNAndMeanBD };

struct ModelConventions {
  FlowTimeConvention flow_time = FlowTimeConvention::kNoiseAt0DataAt1;
  BaseVelocityConvention v_base_bar =
      BaseVelocityConvention::kMeanMaskedK0Velocity;
  FlowHistoryConvention h_flow =
      FlowHistoryConvention::kProjectedMeanMaskedXNAndMeanBD;
};

// config.json "rtc" (optional): what the package says about real-time
// chunking (docs/MODELS.md, "Real-time chunking"). Without the section the
// defaults below apply and ToJson writes none, so the packages written
// before it keep their bytes and fingerprints.
struct RtcConfig {
  // beta, the largest guidance weight of the GUIDED modes, for a request
  // that leaves options.rtc.max_guidance_weight at 0. LeRobot's value for
  // 10-step flows; (0, 1000].
  float max_guidance_weight = 10.0f;
  // Whether the weights were trained for training-time RTC (RTC_MODE_PREFIX:
  // the first d action tokens clean at flow time 1), and the largest delay
  // d sampled in that training, in [1, action.horizon]; 0 when not trained.
  bool prefix_trained = false;
  int prefix_max_delay_steps = 0;
};

struct ModelConfig {
  std::string name;  // "tiny", "small", "base", ...
  int format_version = 1;

  // Images: square `image_size` pixels, split into patch_size patches.
  int image_size = 32;
  int patch_size = 8;
  ResizePolicy resize_policy = ResizePolicy::kLetterbox;

  int max_text_tokens = 32;  // BOS + bytes + EOS, padded with PAD
  int state_dim = 8;

  // VLM F_Theta: backbone blocks then GC extension blocks.
  int vlm_hidden_dim = 64;
  int vlm_num_heads = 4;
  int vlm_mlp_dim = 256;
  int backbone_layers = 2;
  int gc_layers = 1;

  // GC head over K codes; codebook (K x gc_codebook_dim) when dim > 0.
  int gc_codebook_size = 64;
  int gc_codebook_dim = 16;

  // GeometryReader: learned pooling queries, and which ActionExpert blocks
  // receive a reader cross-attention update.
  int reader_num_queries = 8;
  std::vector<int> reader_blocks = {0, 1};

  // ActionExpert A_Psi.
  int action_hidden_dim = 64;
  int action_num_heads = 4;
  int action_mlp_dim = 256;
  int action_layers = 2;

  // Action chunk: horizon H_A rows of action_dim (the 32-wide transport
  // row). physical_dims are indices into the row; dim_names name them.
  int action_horizon = 10;
  int action_dim = 32;
  std::vector<int> physical_dims;
  std::vector<std::string> dim_names;

  int flow_steps = 10;  // N Euler steps, delta_tau = 1 / N

  // The open points of the paper as this package was trained; FromJson
  // refuses any value this server does not implement.
  ModelConventions conventions;

  // GCRF (frozen residual stage).
  int gcrf_context_part_dim = 32;  // each of v_base, g_GC, h_flow
  int gcrf_hidden_dim = 64;
  float residual_scale_epsilon = 0.2f;
  float selection_margin = 0.0f;  // m: keep mu iff Q(c,mu) > Q(c,0) + m
  float router_threshold = 0.5f;  // b_t = 1 iff sigmoid(logit) >= this
  // Whether Stage 4 trained the router, residual and value head
  // (config.json gcrf.trained, optional, default true). A package whose
  // GCRF keeps its initialization says false, and a request that leaves
  // its GCRF mode unset is then served with GCRF off (not the router).
  bool gcrf_trained = true;

  // Normalization stats: state (state_dim) and action (action_dim).
  std::vector<float> state_mean, state_std;
  std::vector<float> action_mean, action_std;

  // The "rtc" section as config.json gives it; absent: rtc_settings() are
  // the defaults.
  std::optional<RtcConfig> rtc;
  RtcConfig rtc_settings() const { return rtc.value_or(RtcConfig()); }

  int num_patches_per_view() const {
    return (image_size / patch_size) * (image_size / patch_size);
  }
  int gcrf_context_dim() const { return 3 * gcrf_context_part_dim; }
  // Token layout of the VLM sequence: text, state, patches (view-major),
  // GC queries (view-major).
  int vlm_sequence_length() const {
    return max_text_tokens + 1 + kNumViews * num_patches_per_view() + kGcSlots;
  }

  // The F32 parameters of the module tree this config builds (GcvlaPolicy
  // and its submodules), counted from the sizes alone, before anything is
  // allocated: what its model.safetensors must hold. Below 10^13 for any
  // config FromJson accepts, so it never overflows.
  uint64_t ParameterCount() const;

  // Parses and validates config.json text. The error names the first bad
  // field and quotes its value, e.g. "config.json: image.patch_size=5 must
  // divide image.size=32".
  static absl::StatusOr<ModelConfig> FromJson(const std::string& json_text);
  // Canonical JSON (sorted keys, 2-space indent, trailing newline):
  // FromJson(c.ToJson()) == c, and ToJson is byte-stable.
  std::string ToJson() const;
};

bool operator==(const RtcConfig& a, const RtcConfig& b);
bool operator==(const ModelConfig& a, const ModelConfig& b);

}  // namespace gcvla

#endif  // GCVLA_MODELS_MODEL_CONFIG_H_

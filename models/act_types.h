// Plain, torch-free types that cross the PolicyModel boundary: one prepared
// observation with its per-row options in, one result out. server/ builds
// ActInputs (decoded, resized images; tokenized text) without libtorch.
#ifndef GCVLA_MODELS_ACT_TYPES_H_
#define GCVLA_MODELS_ACT_TYPES_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "models/model_config.h"

namespace gcvla {

enum class GcrfMode { kRouter, kOff, kForcedOn };
enum class ResidualPlacement { kAllSteps, kTerminalImpulse, kFirstStepImpulse };
enum class ReaderMode { kFull, kRemoved, kHeadSlotsOnly, kWristSlotsOnly };
// Real-time chunking (docs/MODELS.md): off; inference-time guidance toward
// the previous chunk with the paper's soft weights, or with a hard mask;
// training-time RTC with the first delay_steps actions given clean.
enum class RtcMode { kOff, kGuided, kGuidedHard, kPrefix };

// What one replan hands to the next: the previous replan's flow-history
// feature (gcrf_context_part_dim floats), the chunk it answered (for RTC)
// and its step index. step == 0 means episode start (both empty).
struct FlowHistory {
  int64_t step = 0;
  std::vector<float> h_flow;  // empty at step 0
  // x_N of the previous replan in normalized model space, after any
  // terminal impulse, on the physical dims only: H_A x physical_dims.size()
  // row-major. Empty at step 0.
  std::vector<float> previous_chunk;
};

// Per-request RTC. s = executed_steps, d = delay_steps, H = action_horizon:
// d <= s <= H - d. The target of action i is the previous chunk's action
// s + i, for i < H - s.
struct RtcOptions {
  RtcMode mode = RtcMode::kOff;
  // 64-bit so that any wire (uint32) value is checked as it was sent.
  int64_t executed_steps = 0;
  int64_t delay_steps = 0;
  // beta of the GUIDED modes; 0: the package's rtc.max_guidance_weight.
  float max_guidance_weight = 0.f;
};

struct ActOptions {
  uint64_t seed = 0;  // seeds this row's x_0 ~ N(0, I) alone
  GcrfMode gcrf_mode = GcrfMode::kRouter;
  ResidualPlacement placement = ResidualPlacement::kAllSteps;
  ReaderMode reader_mode = ReaderMode::kFull;
  // Stage-4 collection (exploration): > 0 replaces the value-guided
  // selection with a sampled latent z = mu + latent_sigma * eps, eps ~ N(0, I)
  // drawn from the row's seed on a stream of its own (x_0 is unchanged), so
  // the same request still gives the same answer. 0: selection as usual.
  float latent_sigma = 0.f;
  // Applied only when history.previous_chunk is there (not at step 0).
  RtcOptions rtc;
};

// One observation, already prepared: images decoded and resized to
// image_size x image_size RGB8 (row-major HWC); text tokenized.
struct ActInput {
  std::array<bool, kNumViews> view_present = {false, false, false};
  std::array<std::vector<uint8_t>, kNumViews> images;  // empty if absent
  std::vector<int32_t> text_tokens;  // exactly max_text_tokens, PAD-filled
  std::vector<float> state;          // state_dim raw (un-normalized) floats
  FlowHistory history;
  ActOptions options;
};

struct ActResult {
  // H_A x action_dim row-major, un-normalized, zero on non-physical dims.
  std::vector<float> action_chunk;
  // GC diagnostics over the 300 slots (view-major, 10x10 row-major).
  std::vector<int32_t> gc_tokens;
  std::vector<float> gc_confidence;
  std::vector<bool> gc_slot_valid;
  std::vector<float> gc_magnitude;  // 300 floats; empty without a codebook
  // GCRF diagnostics.
  float router_probability = 0.f;
  bool router_decision = false;     // b_t from the router alone
  bool intervened = false;          // b_t after the row's GcrfMode
  float q_mu = 0.f;                 // Q(c, mu)
  float q_zero = 0.f;               // Q(c, 0)
  bool mu_selected = false;         // z = mu
  float correction_inf_norm = 0.f;  // ||d_t||_inf of the selected d_t
  // What Stage 4 learns from (server/rollout_log.h): the context c_t
  // (gcrf_context_dim), mu_theta(c_t) and the latent z behind d_t (each
  // H_A x action_dim row-major): mu or 0 as selected, or the sampled one
  // under latent_sigma > 0.
  std::vector<float> gcrf_context;
  std::vector<float> mu;
  std::vector<float> latent;
  FlowHistory next_history;
  // RTC diagnostics; all zero (applied false) when RTC was off or had no
  // previous chunk.
  struct Rtc {
    bool applied = false;
    int executed_steps = 0;  // s and d used
    int delay_steps = 0;
    // max over i < d and the physical dims of |answer_i - Y_i|, and the RMS
    // over d <= i < H - s, in the response's (un-normalized) action units.
    float prefix_max_abs_error = 0.f;
    float overlap_rms_error = 0.f;
    float guidance_weight_max = 0.f;  // largest w(tau) used; 0 for PREFIX
  } rtc;
};

// Byte-level tokenization: BOS, UTF-8 bytes, EOS, then PAD to max_tokens.
// Text longer than max_tokens - 2 bytes is truncated (EOS always kept).
std::vector<int32_t> TokenizeInstruction(const std::string& text,
                                         int max_tokens);

}  // namespace gcvla

#endif  // GCVLA_MODELS_ACT_TYPES_H_

// Real-time chunking (RTC; Black, Galliker, Levine 2025, arXiv 2506.07339),
// its torch-free parts: the prefix weights W of the paper's eq. 5, the
// guidance weight schedule w(tau), and the checks on a request's RtcOptions
// against a package. The flow integration that uses them is
// GcvlaPolicyImpl::Integrate (models/gcvla_policy.cc); docs/MODELS.md has
// the math in this project's flow-time convention. Pure functions.
#ifndef GCVLA_MODELS_RTC_H_
#define GCVLA_MODELS_RTC_H_

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "models/act_types.h"
#include "models/model_config.h"

namespace gcvla {

// W_i for i in [0, horizon), with s = executed_steps, d = delay_steps
// (d <= s <= horizon - d):
//   kGuided (eq. 5):  1 for i < d;  c_i (e^c_i - 1) / (e - 1) with
//                     c_i = (H - s - i) / (H - s - d + 1) for d <= i < H - s;
//                     0 for i >= H - s.
//   kGuidedHard:      1 for i < d, else 0.
//   kOff, kPrefix:    all 0 (no guidance).
std::vector<double> RtcPrefixWeights(RtcMode mode, int horizon,
                                     int executed_steps, int delay_steps);

// w(tau) = min(beta, (1 - tau) / (tau r^2)), r^2 = (1 - tau)^2 / (tau^2 +
// (1 - tau)^2), with w(0) = beta; tau in [0, 1) is the flow time of the
// Euler step (noise at 0, data at 1).
double RtcGuidanceWeight(double tau, double max_guidance_weight);

// OK when `rtc` fits a package with `config`: s <= H, d <= s, d <= H - s,
// beta finite and >= 0 (INVALID_ARGUMENT "options.rtc.<field>: ..." quoting
// the value), and for kPrefix a package trained for it
// (FAILED_PRECONDITION naming `package`, e.g. "tiny (sha256:...)") with d
// within its rtc.prefix_max_delay_steps (INVALID_ARGUMENT).
absl::Status CheckRtcOptions(const ModelConfig& config,
                             absl::string_view package, const RtcOptions& rtc);

}  // namespace gcvla

#endif  // GCVLA_MODELS_RTC_H_

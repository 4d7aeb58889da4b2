#include "models/rtc.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

absl::Status FieldError(absl::string_view field, absl::string_view message) {
  return absl::InvalidArgumentError(
      absl::StrCat("options.rtc.", field, ": ", message));
}

}  // namespace

std::vector<double> RtcPrefixWeights(RtcMode mode, int horizon,
                                     int executed_steps, int delay_steps) {
  std::vector<double> weights(std::max(horizon, 0), 0.0);
  if (mode != RtcMode::kGuided && mode != RtcMode::kGuidedHard) return weights;
  const int overlap_end = horizon - executed_steps;  // H - s
  for (int i = 0; i < horizon; ++i) {
    if (i < delay_steps) {
      weights[i] = 1.0;
    } else if (mode == RtcMode::kGuided && i < overlap_end) {
      const double c =
          double(overlap_end - i) / double(overlap_end - delay_steps + 1);
      weights[i] = c * std::expm1(c) / std::expm1(1.0);
    }
  }
  return weights;
}

double RtcGuidanceWeight(double tau, double max_guidance_weight) {
  if (tau <= 0.0) return max_guidance_weight;
  const double one_minus = 1.0 - tau;
  const double r_squared =
      one_minus * one_minus / (tau * tau + one_minus * one_minus);
  return std::min(max_guidance_weight, one_minus / (tau * r_squared));
}

absl::Status CheckRtcOptions(const ModelConfig& config,
                             absl::string_view package, const RtcOptions& rtc) {
  const int64_t horizon = config.action_horizon;
  const int64_t s = rtc.executed_steps, d = rtc.delay_steps;
  if (s < 0 || s > horizon) {
    return FieldError("executed_steps",
                      absl::StrCat(s, " is outside [0, ", horizon,
                                   "] (the action horizon H = ", horizon, ")"));
  }
  if (d < 0 || d > s) {
    return FieldError("delay_steps",
                      absl::StrCat(d, " is more than executed_steps = ", s,
                                   " (the delay d must satisfy d <= s)"));
  }
  if (d > horizon - s) {
    return FieldError(
        "delay_steps",
        absl::StrCat(d, " is more than H - executed_steps = ", horizon - s,
                     " (H = ", horizon, "; d <= H - s)"));
  }
  if (!std::isfinite(rtc.max_guidance_weight) || rtc.max_guidance_weight < 0) {
    return FieldError(
        "max_guidance_weight",
        absl::StrCat(rtc.max_guidance_weight,
                     " must be finite and >= 0 (0: the package default ",
                     config.rtc_settings().max_guidance_weight, ")"));
  }
  if (rtc.mode != RtcMode::kPrefix) return absl::OkStatus();
  const RtcConfig settings = config.rtc_settings();
  if (!settings.prefix_trained) {
    return absl::FailedPreconditionError(absl::StrCat(
        "options.rtc.mode: prefix (training-time RTC) needs a package trained "
        "for it, and package ",
        package,
        " is not (its config.json does not set rtc.prefix_trained); use "
        "guided or guided_hard with this package"));
  }
  if (d > settings.prefix_max_delay_steps) {
    return FieldError(
        "delay_steps",
        absl::StrCat(d, " is more than the ", settings.prefix_max_delay_steps,
                     " package ", package,
                     " was trained for (rtc.prefix_max_delay_steps) in "
                     "prefix mode"));
  }
  return absl::OkStatus();
}

}  // namespace gcvla

#include "client/rtc_flags.h"

#include <cmath>
#include <limits>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "proto/enum_names.h"

namespace gcvla::client {
namespace {

absl::Status CheckSteps(absl::string_view flag, int64_t value) {
  constexpr int64_t kWireMax = std::numeric_limits<uint32_t>::max();
  if (value >= 0 && value <= kWireMax) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat(
      flag, "=", value, ": must be in [0, ", kWireMax,
      "] (control steps; the server checks it against the action horizon)"));
}

}  // namespace

absl::StatusOr<v1::RtcOptions> RtcOptionsFromFlags(const RtcFlagValues& flags) {
  absl::StatusOr<v1::RtcMode> mode =
      ParseWireName<v1::RtcMode>(flags.mode, "--rtc_mode");
  if (!mode.ok()) return mode.status();
  for (const absl::Status& s :
       {CheckSteps("--rtc_executed_steps", flags.executed_steps),
        CheckSteps("--rtc_delay_steps", flags.delay_steps)}) {
    if (!s.ok()) return s;
  }
  // NaN, infinities and negatives travel as they are: the server refuses
  // them naming options.rtc.max_guidance_weight. A finite double past
  // float's range would arrive as an infinity the user never typed.
  const double beta = flags.max_guidance_weight;
  if (std::isfinite(beta) &&
      std::abs(beta) > std::numeric_limits<float>::max()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--rtc_max_guidance_weight=", beta,
                     ": beyond float range (the wire's type)"));
  }
  v1::RtcOptions options;
  options.set_mode(*mode);
  options.set_executed_steps(static_cast<uint32_t>(flags.executed_steps));
  options.set_delay_steps(static_cast<uint32_t>(flags.delay_steps));
  options.set_max_guidance_weight(static_cast<float>(beta));
  return options;
}

}  // namespace gcvla::client

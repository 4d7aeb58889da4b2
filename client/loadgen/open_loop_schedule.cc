#include "client/loadgen/open_loop_schedule.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace gcvla::loadgen {

absl::StatusOr<OpenLoopSchedule> OpenLoopSchedule::Create(double rate_rps) {
  if (!std::isfinite(rate_rps) || rate_rps <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("rate_rps must be finite and > 0, got ", rate_rps));
  }
  return OpenLoopSchedule(rate_rps);
}

int64_t OpenLoopSchedule::SendOffsetUs(int64_t index) const {
  return static_cast<int64_t>(
      std::llround(static_cast<double>(index) * 1e6 / rate_rps_));
}

int64_t OpenLoopSchedule::RequestsWithin(int64_t duration_us) const {
  if (duration_us <= 0) return 0;
  // Estimate, then correct for rounding at the boundary.
  int64_t n = static_cast<int64_t>(
      std::ceil(static_cast<double>(duration_us) * rate_rps_ / 1e6));
  while (n > 0 && SendOffsetUs(n - 1) >= duration_us) --n;
  while (SendOffsetUs(n) < duration_us) ++n;
  return n;
}

}  // namespace gcvla::loadgen

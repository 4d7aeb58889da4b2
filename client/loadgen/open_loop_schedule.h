// The send times of an open-loop run: request i is due i / rate_rps seconds
// after the start, whatever happened to earlier requests (a fixed-rate
// arrival process, as in perf_analyzer's --request-rate-range). Immutable
// after Create(); safe from any thread.
#ifndef GCVLA_CLIENT_LOADGEN_OPEN_LOOP_SCHEDULE_H_
#define GCVLA_CLIENT_LOADGEN_OPEN_LOOP_SCHEDULE_H_

#include <cstdint>

#include "absl/status/statusor.h"

namespace gcvla::loadgen {

class OpenLoopSchedule {
 public:
  // `rate_rps` must be finite and > 0 (quoted otherwise).
  static absl::StatusOr<OpenLoopSchedule> Create(double rate_rps);

  // Microseconds after the start at which request `index` (0-based) is due,
  // rounded to the nearest µs.
  int64_t SendOffsetUs(int64_t index) const;

  // How many requests fall due strictly before `duration_us`.
  int64_t RequestsWithin(int64_t duration_us) const;

  double rate_rps() const { return rate_rps_; }

 private:
  explicit OpenLoopSchedule(double rate_rps) : rate_rps_(rate_rps) {}

  double rate_rps_;
};

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_OPEN_LOOP_SCHEDULE_H_

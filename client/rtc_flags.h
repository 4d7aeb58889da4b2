#ifndef GCVLA_CLIENT_RTC_FLAGS_H_
#define GCVLA_CLIENT_RTC_FLAGS_H_

// The real-time chunking options as the command-line tools take them
// (gcvla_client, gcvla_loadgen: --rtc_mode, --rtc_executed_steps,
// --rtc_delay_steps, --rtc_max_guidance_weight), turned into the wire's
// RtcOptions. Only what the wire cannot carry is refused here; the rules
// that depend on the package (s <= H, d <= s, d <= H - s, beta finite and
// >= 0) are the server's, which names the options.rtc field. Stateless and
// thread-safe.

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

struct RtcFlagValues {
  // off | guided | guided_hard | prefix (proto/enum_names.h).
  std::string mode = "off";
  // s and d, in control steps; each in [0, 2^32) (uint32 on the wire).
  int64_t executed_steps = 0;
  int64_t delay_steps = 0;
  // beta; 0: the package's default. Any double a float can hold.
  double max_guidance_weight = 0;
};

// INVALID_ARGUMENT naming the flag and quoting the value: a mode name the
// proto does not have (listing the choices), s or d negative or past
// uint32, beta beyond float range.
absl::StatusOr<v1::RtcOptions> RtcOptionsFromFlags(const RtcFlagValues& flags);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_RTC_FLAGS_H_

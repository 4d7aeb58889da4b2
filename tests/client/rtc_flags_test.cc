#include "client/rtc_flags.h"

#include <cmath>
#include <limits>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

using ::testing::HasSubstr;

RtcFlagValues Flags(std::string mode, int64_t s, int64_t d, double beta) {
  RtcFlagValues flags;
  flags.mode = std::move(mode);
  flags.executed_steps = s;
  flags.delay_steps = d;
  flags.max_guidance_weight = beta;
  return flags;
}

TEST(RtcOptionsFromFlagsTest, MapsEveryModeNameAndTheNumbers) {
  const std::pair<const char*, v1::RtcMode> modes[] = {
      {"off", v1::RTC_MODE_OFF},
      {"guided", v1::RTC_MODE_GUIDED},
      {"guided_hard", v1::RTC_MODE_GUIDED_HARD},
      {"prefix", v1::RTC_MODE_PREFIX}};
  for (const auto& [name, mode] : modes) {
    absl::StatusOr<v1::RtcOptions> rtc =
        RtcOptionsFromFlags(Flags(name, 5, 2, 2.5));
    ASSERT_TRUE(rtc.ok()) << name << ": " << rtc.status();
    EXPECT_EQ(rtc->mode(), mode) << name;
    EXPECT_EQ(rtc->executed_steps(), 5u);
    EXPECT_EQ(rtc->delay_steps(), 2u);
    EXPECT_EQ(rtc->max_guidance_weight(), 2.5f);
  }
  EXPECT_EQ(RtcOptionsFromFlags(RtcFlagValues())->mode(), v1::RTC_MODE_OFF);
}

TEST(RtcOptionsFromFlagsTest, UnknownModeNamesTheFlagAndTheChoices) {
  for (const char* bad : {"bogus", "unspecified", "GUIDED", ""}) {
    absl::StatusOr<v1::RtcOptions> rtc =
        RtcOptionsFromFlags(Flags(bad, 0, 0, 0));
    EXPECT_EQ(rtc.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(rtc.status().message(),
                HasSubstr(absl::StrCat("--rtc_mode: unknown value \"", bad,
                                       "\"; expected one of off, guided, "
                                       "guided_hard, prefix")));
  }
}

TEST(RtcOptionsFromFlagsTest, StepsTheWireCannotCarryNameTheirFlag) {
  EXPECT_EQ(RtcOptionsFromFlags(Flags("guided", -1, 0, 0)).status().message(),
            "--rtc_executed_steps=-1: must be in [0, 4294967295] (control "
            "steps; the server checks it against the action horizon)");
  EXPECT_THAT(
      RtcOptionsFromFlags(Flags("guided", 5, 4294967296, 0)).status().message(),
      HasSubstr("--rtc_delay_steps=4294967296: must be in [0, 4294967295]"));
  // The largest wire value travels: the server refuses it against H.
  EXPECT_EQ(
      RtcOptionsFromFlags(Flags("guided", 4294967295, 0, 0))->executed_steps(),
      4294967295u);
}

TEST(RtcOptionsFromFlagsTest, BetaBeyondFloatIsRefusedOtherBadBetasTravel) {
  EXPECT_EQ(RtcOptionsFromFlags(Flags("guided", 4, 2, 1e39)).status().message(),
            "--rtc_max_guidance_weight=1e+39: beyond float range (the wire's "
            "type)");
  // Negative or not finite: the server's to refuse, naming
  // options.rtc.max_guidance_weight.
  EXPECT_EQ(
      RtcOptionsFromFlags(Flags("guided", 4, 2, -0.5))->max_guidance_weight(),
      -0.5f);
  EXPECT_TRUE(
      std::isnan(RtcOptionsFromFlags(Flags("guided", 4, 2, std::nan("")))
                     ->max_guidance_weight()));
  EXPECT_TRUE(std::isinf(
      RtcOptionsFromFlags(
          Flags("guided", 4, 2, std::numeric_limits<double>::infinity()))
          ->max_guidance_weight()));
}

}  // namespace
}  // namespace gcvla::client

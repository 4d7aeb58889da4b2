// The text exposition format 0.0.4 written for a small registry, byte for
// byte, with label escaping and value formatting.
#include "metrics/text_format.h"

#include <gtest/gtest.h>

#include <cmath>

#include "metrics/builder.h"
#include "metrics/registry.h"

namespace gcvla {
namespace metrics {
namespace {

TEST(TextFormatTest, SmallRegistryIsExactlyTheExpectedText) {
  Registry registry;
  auto& requests = BuildCounter()
                       .Name("app_requests_total")
                       .Help("Requests.")
                       .LabelNames({"rpc", "code"})
                       .Register(registry);
  requests.Add({{"rpc", "Act"}, {"code", "OK"}}).Increment(37);
  requests.Add({{"rpc", "Act"}, {"code", "INVALID_ARGUMENT"}}).Increment(5);
  BuildGauge()
      .Name("app_queue_depth")
      .Help("Queued\nnow \\ here.")
      .Register(registry)
      .Add({})
      .Set(3);
  Histogram& latency =
      BuildHistogram()
          .Name("app_latency_seconds")
          .Help("Latency.")
          .LabelNames({"rpc"})
          .Register(registry)
          .Add({{"rpc", "Act"}}, std::vector<double>{0.25, 1, 4});
  for (double seconds : {0.125, 0.25, 0.5, 8.0}) latency.Observe(seconds);

  EXPECT_EQ(FormatText(registry.Collect()),
            "# HELP app_latency_seconds Latency.\n"
            "# TYPE app_latency_seconds histogram\n"
            "app_latency_seconds_bucket{rpc=\"Act\",le=\"0.25\"} 2\n"
            "app_latency_seconds_bucket{rpc=\"Act\",le=\"1\"} 3\n"
            "app_latency_seconds_bucket{rpc=\"Act\",le=\"4\"} 3\n"
            "app_latency_seconds_bucket{rpc=\"Act\",le=\"+Inf\"} 4\n"
            "app_latency_seconds_sum{rpc=\"Act\"} 8.875\n"
            "app_latency_seconds_count{rpc=\"Act\"} 4\n"
            "# HELP app_queue_depth Queued\\nnow \\\\ here.\n"
            "# TYPE app_queue_depth gauge\n"
            "app_queue_depth 3\n"
            "# HELP app_requests_total Requests.\n"
            "# TYPE app_requests_total counter\n"
            "app_requests_total{rpc=\"Act\",code=\"INVALID_ARGUMENT\"} 5\n"
            "app_requests_total{rpc=\"Act\",code=\"OK\"} 37\n");
}

TEST(TextFormatTest, LabelValuesEscapeBackslashQuoteAndNewline) {
  EXPECT_EQ(EscapeLabelValue("plain"), "plain");
  EXPECT_EQ(EscapeLabelValue("a\\b"), "a\\\\b");
  EXPECT_EQ(EscapeLabelValue("say \"hi\""), "say \\\"hi\\\"");
  EXPECT_EQ(EscapeLabelValue("two\nlines"), "two\\nlines");

  Registry registry;
  BuildGauge()
      .Name("info")
      .Help("i")
      .LabelNames({"path"})
      .Register(registry)
      .Add({{"path", "C:\\x \"y\"\n"}})
      .Set(1);
  EXPECT_EQ(FormatText(registry.Collect()),
            "# HELP info i\n# TYPE info gauge\n"
            "info{path=\"C:\\\\x \\\"y\\\"\\n\"} 1\n");
}

TEST(TextFormatTest, ValuesAreShortestRoundTripAndSpecialsAreNamed) {
  EXPECT_EQ(FormatValue(0), "0");
  EXPECT_EQ(FormatValue(1), "1");
  EXPECT_EQ(FormatValue(0.0001), "0.0001");
  EXPECT_EQ(FormatValue(0.1), "0.1");
  EXPECT_EQ(FormatValue(1234567), "1234567");
  EXPECT_EQ(FormatValue(1e-9), "1e-09");
  EXPECT_EQ(FormatValue(2.5e20), "2.5e+20");
  EXPECT_EQ(FormatValue(1765500000.25), "1765500000.25");
  EXPECT_EQ(FormatValue(INFINITY), "+Inf");
  EXPECT_EQ(FormatValue(-INFINITY), "-Inf");
  EXPECT_EQ(FormatValue(std::nan("")), "NaN");
}

TEST(TextFormatTest, FamilyWithoutSeriesStillHasHelpAndType) {
  Registry registry;
  BuildCounter()
      .Name("empty_total")
      .Help("Nothing yet.")
      .LabelNames({"code"})
      .Register(registry);
  EXPECT_EQ(FormatText(registry.Collect()),
            "# HELP empty_total Nothing yet.\n# TYPE empty_total counter\n");
}

}  // namespace
}  // namespace metrics
}  // namespace gcvla

// The named-label API: families built by BuildCounter/BuildGauge/
// BuildHistogram, series looked up by label name in any order, their exact
// exposition, and the aborts for a label the family lacks or leaves out.
#include "metrics/builder.h"

#include <gtest/gtest.h>

#include <vector>

#include "metrics/registry.h"
#include "metrics/text_format.h"

namespace gcvla {
namespace metrics {
namespace {

TEST(BuilderTest, LabelsInAnyOrderGiveTheSameSeries) {
  Registry registry;
  Family<Counter>& requests = BuildCounter()
                                  .Name("app_requests_total")
                                  .Help("Requests.")
                                  .LabelNames({"rpc", "code"})
                                  .Register(registry);
  Counter& forward = requests.Add({{"rpc", "Act"}, {"code", "OK"}});
  Counter& backward = requests.Add({{"code", "OK"}, {"rpc", "Act"}});
  EXPECT_EQ(&forward, &backward);
  EXPECT_NE(&requests.Add({{"rpc", "OK"}, {"code", "Act"}}), &forward);
  forward.Increment(2);
  backward.Increment(3);
  EXPECT_EQ(forward.Value(), 5.0);
  const FamilySnapshot snapshot = requests.Collect();
  ASSERT_EQ(snapshot.series.size(), 2u);
  // Values are kept in LabelNames() order, whatever order Add() got them in.
  EXPECT_EQ(snapshot.series[0].label_values,
            (std::vector<std::string>{"Act", "OK"}));
  EXPECT_EQ(snapshot.series[0].value, 5.0);
}

TEST(BuilderTest, FamilyBuiltByNameIsExposedInLabelNameOrder) {
  Registry registry;
  // Label names deliberately not in alphabetical order: the exposition
  // follows LabelNames(), not the map's order.
  auto& info = BuildGauge()
                   .Name("app_info")
                   .Help("Build; always 1.")
                   .LabelNames({"version", "commit"})
                   .Register(registry);
  info.Add({{"commit", "abc"}, {"version", "1.2"}}).Set(1);
  Histogram& latency = BuildHistogram()
                           .Name("app_latency_seconds")
                           .Help("Latency.")
                           .LabelNames({"rpc"})
                           .Register(registry)
                           .Add({{"rpc", "Act"}}, std::vector<double>{0.5});
  latency.Observe(0.25);
  latency.Observe(2);
  BuildCounter()
      .Name("app_total")
      .Help("All.")
      .Register(registry)
      .Add({})
      .Increment(7);

  EXPECT_EQ(FormatText(registry.Collect()),
            "# HELP app_info Build; always 1.\n"
            "# TYPE app_info gauge\n"
            "app_info{version=\"1.2\",commit=\"abc\"} 1\n"
            "# HELP app_latency_seconds Latency.\n"
            "# TYPE app_latency_seconds histogram\n"
            "app_latency_seconds_bucket{rpc=\"Act\",le=\"0.5\"} 1\n"
            "app_latency_seconds_bucket{rpc=\"Act\",le=\"+Inf\"} 2\n"
            "app_latency_seconds_sum{rpc=\"Act\"} 2.25\n"
            "app_latency_seconds_count{rpc=\"Act\"} 2\n"
            "# HELP app_total All.\n"
            "# TYPE app_total counter\n"
            "app_total 7\n");
}

TEST(BuilderDeathTest, UnknownLabelNameAbortsNamingFamilyAndLabel) {
  Registry registry;
  Family<Counter>& requests = BuildCounter()
                                  .Name("app_requests_total")
                                  .LabelNames({"rpc", "code"})
                                  .Register(registry);
  EXPECT_DEATH(requests.Add({{"rpc", "Act"}, {"colour", "OK"}}),
               "family \"app_requests_total\" has no label \"colour\"");
}

TEST(BuilderDeathTest, MissingLabelAbortsNamingFamilyAndLabel) {
  Registry registry;
  Family<Histogram>& latency = BuildHistogram()
                                   .Name("app_latency_seconds")
                                   .LabelNames({"rpc", "code"})
                                   .Register(registry);
  EXPECT_DEATH(latency.Add({{"rpc", "Act"}}, std::vector<double>{1}),
               "family \"app_latency_seconds\" needs a value for label "
               "\"code\"");
  Family<Gauge>& depth =
      BuildGauge().Name("app_queue_depth").Register(registry);
  EXPECT_DEATH(depth.Add({{"rpc", "Act"}}),
               "family \"app_queue_depth\" has no label \"rpc\"");
}

TEST(BuilderDeathTest, BadNamesAbortAtRegister) {
  Registry registry;
  EXPECT_DEATH(BuildCounter().Help("no name").Register(registry),
               "invalid metric name: \"\"");
  EXPECT_DEATH(
      BuildHistogram().Name("h_seconds").LabelNames({"le"}).Register(registry),
      "invalid label name for h_seconds: \"le\"");
  EXPECT_DEATH(BuildGauge()
                   .Name("g")
                   .LabelNames({"rpc", "code", "rpc"})
                   .Register(registry),
               "label named twice for g: \"rpc\"");
}

}  // namespace
}  // namespace metrics
}  // namespace gcvla

// Counter, Gauge and Histogram values, the Registry's families, and exact
// sums under concurrent updates.
#include <gtest/gtest.h>

#include <thread>
#include <vector>

#include "metrics/builder.h"
#include "metrics/registry.h"

namespace gcvla {
namespace metrics {
namespace {

TEST(CounterTest, IncrementsAddUpAndNegativeDeltasAreIgnored) {
  Counter counter;
  counter.Increment();
  counter.Increment(2.5);
  counter.Increment(-4);
  EXPECT_EQ(counter.Value(), 3.5);
}

TEST(GaugeTest, SetIncrementAndDecrement) {
  Gauge gauge;
  gauge.Set(10);
  gauge.Increment(3);
  gauge.Decrement();
  EXPECT_EQ(gauge.Value(), 12);
  gauge.Decrement(20);
  EXPECT_EQ(gauge.Value(), -8);
}

TEST(HistogramTest, BucketsAreInclusiveUpperBoundsAndCumulative) {
  Histogram histogram({1, 2, 4});
  for (double v : {0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 100.0}) {
    histogram.Observe(v);
  }
  EXPECT_EQ(histogram.CumulativeCount(0), 2u);  // 0.5, 1
  EXPECT_EQ(histogram.CumulativeCount(1), 4u);  // + 1.5, 2
  EXPECT_EQ(histogram.CumulativeCount(2), 6u);  // + 3, 4
  EXPECT_EQ(histogram.CumulativeCount(3), 8u);  // +Inf
  EXPECT_EQ(histogram.Sum(), 117.0);
  SeriesSnapshot snapshot;
  histogram.CollectInto(&snapshot);
  ASSERT_EQ(snapshot.buckets.size(), 3u);
  EXPECT_EQ(snapshot.buckets[1].first, 2.0);
  EXPECT_EQ(snapshot.buckets[1].second, 4u);
  EXPECT_EQ(snapshot.count, 8u);
}

TEST(HistogramTest, NanCountsOnlyInInf) {
  Histogram histogram({1});
  histogram.Observe(std::nan(""));
  EXPECT_EQ(histogram.CumulativeCount(0), 0u);
  EXPECT_EQ(histogram.CumulativeCount(1), 1u);
}

TEST(HistogramTest, BoundsMustBeStrictlyIncreasingAndFinite) {
  EXPECT_TRUE(Histogram::ValidBounds({}));
  EXPECT_TRUE(Histogram::ValidBounds({0, 0.5, 1}));
  EXPECT_FALSE(Histogram::ValidBounds({1, 1}));
  EXPECT_FALSE(Histogram::ValidBounds({2, 1}));
  EXPECT_FALSE(Histogram::ValidBounds({1, INFINITY}));
}

TEST(FamilyTest, SameLabelValuesReturnTheSameSeries) {
  Registry registry;
  Family<Counter>& family =
      BuildCounter().Name("x_total").Help("x").LabelNames({"code"}).Register(
          registry);
  Counter& ok = family.Add({{"code", "OK"}});
  EXPECT_EQ(&family.Add({{"code", "OK"}}), &ok);
  EXPECT_NE(&family.Add({{"code", "INTERNAL"}}), &ok);
  ok.Increment(7);
  const FamilySnapshot snapshot = family.Collect();
  ASSERT_EQ(snapshot.series.size(), 2u);
  EXPECT_EQ(snapshot.series[0].label_values[0], "INTERNAL");  // sorted
  EXPECT_EQ(snapshot.series[1].value, 7.0);
}

TEST(RegistryTest, CollectsFamiliesSortedByName) {
  Registry registry;
  BuildGauge().Name("b_gauge").Help("b").Register(registry);
  BuildCounter().Name("a_total").Help("a").Register(registry);
  BuildHistogram().Name("c_seconds").Help("c").Register(registry);
  const std::vector<FamilySnapshot> families = registry.Collect();
  ASSERT_EQ(families.size(), 3u);
  EXPECT_EQ(families[0].name, "a_total");
  EXPECT_EQ(families[1].name, "b_gauge");
  EXPECT_EQ(families[2].name, "c_seconds");
  EXPECT_EQ(families[2].type, MetricType::kHistogram);
}

TEST(RegistryTest, NamesFollowThePrometheusGrammar) {
  EXPECT_TRUE(Registry::ValidMetricName("gcvla_requests_total"));
  EXPECT_TRUE(Registry::ValidMetricName("job:rate5m"));
  EXPECT_FALSE(Registry::ValidMetricName("1abc"));
  EXPECT_FALSE(Registry::ValidMetricName("a-b"));
  EXPECT_FALSE(Registry::ValidMetricName(""));
  EXPECT_TRUE(Registry::ValidLabelName("rpc"));
  EXPECT_FALSE(Registry::ValidLabelName("__name"));
  EXPECT_FALSE(Registry::ValidLabelName("a:b"));
}

TEST(RegistryDeathTest, DuplicateNameAborts) {
  Registry registry;
  BuildCounter().Name("dup_total").Help("d").Register(registry);
  EXPECT_DEATH(BuildGauge().Name("dup_total").Help("d").Register(registry),
               "registered twice");
}

TEST(ConcurrencyTest, EightThreadsIncrementingSumExactly) {
  Registry registry;
  Counter& counter =
      BuildCounter().Name("c_total").Help("c").Register(registry).Add({});
  Gauge& gauge = BuildGauge().Name("g").Help("g").Register(registry).Add({});
  Histogram& histogram =
      BuildHistogram().Name("h").Help("h").Register(registry).Add(
          {}, std::vector<double>{1, 2});
  constexpr int kThreads = 8;
  constexpr int kPerThread = 100000;
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kPerThread; ++i) {
        counter.Increment();
        gauge.Increment(0.5);
        histogram.Observe(t % 3);  // 0 and 1 land in le=1, 2 in le=2
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(counter.Value(), 800000.0);
  EXPECT_EQ(gauge.Value(), 400000.0);
  // Threads 0,1,3,4,6,7 observe 0 or 1; threads 2 and 5 observe 2.
  EXPECT_EQ(histogram.CumulativeCount(0), 600000u);
  EXPECT_EQ(histogram.CumulativeCount(1), 800000u);
  EXPECT_EQ(histogram.CumulativeCount(2), 800000u);
  // 100000 * (0+1+2+0+1+2+0+1) = 700000
  EXPECT_EQ(histogram.Sum(), 700000.0);
}

}  // namespace
}  // namespace metrics
}  // namespace gcvla

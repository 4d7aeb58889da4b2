// Order statistics of a sample of latencies (or any int64 quantity), by the
// nearest-rank method: the p-th percentile of N sorted samples is the sample
// of rank ceil(p/100 * N) (1-based), clamped to [1, N]; so p50 of 1..100 is
// 50, p99 is 99 and p100 is the max. Every value is one that was observed.
// An empty sample summarizes to count 0 and all values 0. Stateless.
#ifndef GCVLA_CLIENT_LOADGEN_LATENCY_SUMMARY_H_
#define GCVLA_CLIENT_LOADGEN_LATENCY_SUMMARY_H_

#include <cstdint>
#include <vector>

namespace gcvla::loadgen {

struct LatencySummary {
  int64_t count = 0;
  double mean_us = 0;
  int64_t min_us = 0;
  int64_t p50_us = 0;
  int64_t p90_us = 0;
  int64_t p95_us = 0;
  int64_t p99_us = 0;
  int64_t max_us = 0;
};

// Nearest-rank percentile of `sorted` (ascending); `percent` in [0, 100].
// 0 for an empty sample.
int64_t NearestRankPercentile(const std::vector<int64_t>& sorted,
                              double percent);

// Sorts a copy of `samples_us` and summarizes it.
LatencySummary SummarizeLatencies(std::vector<int64_t> samples_us);

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_LATENCY_SUMMARY_H_

#include "client/loadgen/latency_summary.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace gcvla::loadgen {

int64_t NearestRankPercentile(const std::vector<int64_t>& sorted,
                              double percent) {
  if (sorted.empty()) return 0;
  const double n = static_cast<double>(sorted.size());
  // A small tolerance keeps 0.95 * 100 from rounding up to rank 96.
  int64_t rank = static_cast<int64_t>(std::ceil(percent / 100.0 * n - 1e-9));
  rank = std::clamp<int64_t>(rank, 1, static_cast<int64_t>(sorted.size()));
  return sorted[rank - 1];
}

LatencySummary SummarizeLatencies(std::vector<int64_t> samples_us) {
  LatencySummary summary;
  if (samples_us.empty()) return summary;
  std::sort(samples_us.begin(), samples_us.end());
  summary.count = static_cast<int64_t>(samples_us.size());
  summary.mean_us = std::accumulate(samples_us.begin(), samples_us.end(), 0.0) /
                    static_cast<double>(summary.count);
  summary.min_us = samples_us.front();
  summary.p50_us = NearestRankPercentile(samples_us, 50);
  summary.p90_us = NearestRankPercentile(samples_us, 90);
  summary.p95_us = NearestRankPercentile(samples_us, 95);
  summary.p99_us = NearestRankPercentile(samples_us, 99);
  summary.max_us = samples_us.back();
  return summary;
}

}  // namespace gcvla::loadgen

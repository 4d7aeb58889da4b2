#include "metrics/histogram.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <utility>

namespace gcvla {
namespace metrics {

Histogram::Histogram(std::vector<double> bounds)
    : bounds_(std::move(bounds)),
      counts_(new std::atomic<uint64_t>[bounds_.size() + 1]) {
  if (!ValidBounds(bounds_)) {
    std::fprintf(stderr,
                 "metrics: histogram bounds must be finite and "
                 "strictly increasing\n");
    std::abort();
  }
  for (size_t i = 0; i <= bounds_.size(); ++i) counts_[i] = 0;
}

bool Histogram::ValidBounds(const std::vector<double>& bounds) {
  for (size_t i = 0; i < bounds.size(); ++i) {
    if (!std::isfinite(bounds[i])) return false;
    if (i > 0 && !(bounds[i - 1] < bounds[i])) return false;
  }
  return true;
}

void Histogram::Observe(double value) {
  // First bound >= value (`le` is inclusive); NaN compares false to every
  // bound, so it is counted in +Inf only.
  const size_t bucket =
      std::isnan(value)
          ? bounds_.size()
          : std::lower_bound(bounds_.begin(), bounds_.end(), value) -
                bounds_.begin();
  counts_[bucket].fetch_add(1, std::memory_order_relaxed);
  sum_.Add(value);
}

uint64_t Histogram::CumulativeCount(size_t i) const {
  uint64_t total = 0;
  for (size_t b = 0; b <= std::min(i, bounds_.size()); ++b) {
    total += counts_[b].load(std::memory_order_relaxed);
  }
  return total;
}

void Histogram::CollectInto(SeriesSnapshot* series) const {
  // Read each bucket once and accumulate, so that within one snapshot the
  // buckets are monotone and +Inf equals the count.
  uint64_t cumulative = 0;
  series->buckets.clear();
  for (size_t b = 0; b < bounds_.size(); ++b) {
    cumulative += counts_[b].load(std::memory_order_relaxed);
    series->buckets.emplace_back(bounds_[b], cumulative);
  }
  cumulative += counts_[bounds_.size()].load(std::memory_order_relaxed);
  series->count = cumulative;
  series->sum = Sum();
}

}  // namespace metrics
}  // namespace gcvla

// Histogram: counts observations into explicit buckets (upper bounds, `le`
// inclusive) plus +Inf, with their sum. The bounds are fixed at construction;
// each bucket is its own atomic counter, so Observe() never takes a lock.
// Thread-safe: Observe() and CollectInto() from any thread; a collection
// concurrent with observations sees each observation in its bucket or not.
#ifndef GCVLA_METRICS_HISTOGRAM_H_
#define GCVLA_METRICS_HISTOGRAM_H_

#include <atomic>
#include <cstdint>
#include <memory>
#include <vector>

#include "metrics/atomic_double.h"
#include "metrics/snapshot.h"

namespace gcvla {
namespace metrics {

class Histogram {
 public:
  static constexpr MetricType kType = MetricType::kHistogram;

  // `bounds` must be finite and strictly increasing; others abort (they are
  // constants, so a bad one is a programming error).
  explicit Histogram(std::vector<double> bounds);
  Histogram(const Histogram&) = delete;
  Histogram& operator=(const Histogram&) = delete;

  void Observe(double value);
  // Cumulative count of observations <= bounds()[i]; i == bounds().size()
  // is +Inf, i.e. the total count.
  uint64_t CumulativeCount(size_t i) const;
  double Sum() const { return sum_.Load(); }
  const std::vector<double>& bounds() const { return bounds_; }
  void CollectInto(SeriesSnapshot* series) const;

  // True if `bounds` is usable: finite and strictly increasing.
  static bool ValidBounds(const std::vector<double>& bounds);

 private:
  const std::vector<double> bounds_;
  // One per bound plus +Inf, not cumulative: Observe() touches one.
  std::unique_ptr<std::atomic<uint64_t>[]> counts_;
  AtomicDouble sum_;
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_HISTOGRAM_H_

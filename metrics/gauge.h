// Gauge: a double that goes up and down (queue depth, requests in flight,
// a constant 1 for info series). Owned by its Family, held by reference.
// Thread-safe: every method is lock-free and may be called from any thread.
#ifndef GCVLA_METRICS_GAUGE_H_
#define GCVLA_METRICS_GAUGE_H_

#include "metrics/atomic_double.h"
#include "metrics/snapshot.h"

namespace gcvla {
namespace metrics {

class Gauge {
 public:
  static constexpr MetricType kType = MetricType::kGauge;

  Gauge() = default;
  Gauge(const Gauge&) = delete;
  Gauge& operator=(const Gauge&) = delete;

  void Set(double value) { value_.Store(value); }
  void Increment(double delta = 1.0) { value_.Add(delta); }
  void Decrement(double delta = 1.0) { value_.Add(-delta); }
  double Value() const { return value_.Load(); }
  void CollectInto(SeriesSnapshot* series) const { series->value = Value(); }

 private:
  AtomicDouble value_;
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_GAUGE_H_

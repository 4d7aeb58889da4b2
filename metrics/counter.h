// Counter: a monotonically increasing double (events, seconds, bytes). Held by
// reference from its Family, which owns it for the registry's lifetime.
// Thread-safe: Increment() is lock-free and may be called from any thread.
#ifndef GCVLA_METRICS_COUNTER_H_
#define GCVLA_METRICS_COUNTER_H_

#include "metrics/atomic_double.h"
#include "metrics/snapshot.h"

namespace gcvla {
namespace metrics {

class Counter {
 public:
  static constexpr MetricType kType = MetricType::kCounter;

  Counter() = default;
  Counter(const Counter&) = delete;
  Counter& operator=(const Counter&) = delete;

  // `delta` must be >= 0 (a negative one is ignored: counters never go down).
  void Increment(double delta = 1.0);
  double Value() const { return value_.Load(); }
  void CollectInto(SeriesSnapshot* series) const;

 private:
  AtomicDouble value_;
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_COUNTER_H_

// AtomicDouble: a double that many threads add to without a lock, by
// compare-and-swap on its bit pattern (std::atomic<double>::fetch_add is
// C++20). Owns nothing. Thread-safe: every method, from any thread.
#ifndef GCVLA_METRICS_ATOMIC_DOUBLE_H_
#define GCVLA_METRICS_ATOMIC_DOUBLE_H_

#include <atomic>

namespace gcvla {
namespace metrics {

class AtomicDouble {
 public:
  explicit AtomicDouble(double value = 0.0) : value_(value) {}

  void Add(double delta) {
    double current = value_.load(std::memory_order_relaxed);
    while (!value_.compare_exchange_weak(current, current + delta,
                                         std::memory_order_relaxed)) {
    }
  }
  void Store(double value) { value_.store(value, std::memory_order_relaxed); }
  double Load() const { return value_.load(std::memory_order_relaxed); }

 private:
  std::atomic<double> value_;
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_ATOMIC_DOUBLE_H_

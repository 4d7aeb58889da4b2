// Family<T>: every series of one metric name (a Counter, Gauge or Histogram
// per distinct set of label values), with its help text and label names.
// Owns its series; the references Add() returns stay valid for the family's
// lifetime. Add series at start-up or from bounded label sets only.
// Thread-safe: Add() and Collect() lock; the series themselves are lock-free.
#ifndef GCVLA_SERVER_METRICS_FAMILY_H_
#define GCVLA_SERVER_METRICS_FAMILY_H_

#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "server/metrics/collectable.h"
#include "server/metrics/snapshot.h"

namespace gcvla {
namespace metrics {

template <typename T>
class Family : public Collectable {
 public:
  Family(std::string name, std::string help,
         std::vector<std::string> label_names)
      : name_(std::move(name)),
        help_(std::move(help)),
        label_names_(std::move(label_names)) {}

  // The series for `label_values` (one per label name, in order), created
  // from `args` (T's constructor arguments) the first time. A wrong number of
  // label values is a programming error and aborts.
  template <typename... Args>
  T& Add(const std::vector<std::string>& label_values, Args&&... args) {
    if (label_values.size() != label_names_.size()) {
      std::fprintf(stderr, "metrics: %s takes %zu label values, got %zu\n",
                   name_.c_str(), label_names_.size(), label_values.size());
      std::abort();
    }
    absl::MutexLock lock(&mu_);
    std::unique_ptr<T>& series = series_[label_values];
    if (series == nullptr) {
      series = std::make_unique<T>(std::forward<Args>(args)...);
    }
    return *series;
  }

  FamilySnapshot Collect() const override {
    FamilySnapshot family{name_, help_, T::kType, label_names_, {}};
    absl::MutexLock lock(&mu_);
    for (const auto& [label_values, series] : series_) {
      SeriesSnapshot snapshot;
      snapshot.label_values = label_values;
      series->CollectInto(&snapshot);
      family.series.push_back(std::move(snapshot));
    }
    return family;
  }

  const std::string& name() const { return name_; }

 private:
  const std::string name_;
  const std::string help_;
  const std::vector<std::string> label_names_;
  mutable absl::Mutex mu_;
  // Ordered, so that the exposition is stable.
  std::map<std::vector<std::string>, std::unique_ptr<T>> series_
      ABSL_GUARDED_BY(mu_);
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_SERVER_METRICS_FAMILY_H_

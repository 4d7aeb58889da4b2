// Family<T>: every series of one metric name (a Counter, Gauge or Histogram
// per distinct set of label values), with its help text and label names.
// Built by Builder<T>::Register(); owns its series, and the references Add()
// returns stay valid for the family's lifetime. Add series at start-up or
// from bounded label sets only.
// Thread-safe: Add(), Remove() and Collect() lock; the series themselves are
// lock-free.
#ifndef GCVLA_METRICS_FAMILY_H_
#define GCVLA_METRICS_FAMILY_H_

#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "metrics/collectable.h"
#include "metrics/snapshot.h"

namespace gcvla {
namespace metrics {

// Label name -> label value, e.g. {{"rpc", "Act"}, {"code", "OK"}}.
using Labels = std::map<std::string, std::string>;

template <typename T>
class Family : public Collectable {
 public:
  Family(std::string name, std::string help,
         std::vector<std::string> label_names)
      : name_(std::move(name)),
        help_(std::move(help)),
        label_names_(std::move(label_names)) {}

  // The series for `labels` (a value for each of the family's label names,
  // in any order), created from `args` (T's constructor arguments) the first
  // time. A label the family lacks, or one left out, is a programming error
  // and aborts with a message naming the family and the label.
  template <typename... Args>
  T& Add(const Labels& labels, Args&&... args) {
    std::vector<std::string> label_values = ValuesInOrder(labels);
    absl::MutexLock lock(&mu_);
    std::unique_ptr<T>& series = series_[std::move(label_values)];
    if (series == nullptr) {
      series = std::make_unique<T>(std::forward<Args>(args)...);
    }
    return *series;
  }

  // Drops the series for `labels` (no effect when there is none). A
  // reference Add() returned for it is dangling afterwards: only for series
  // whose owner is gone (an unloaded model version), so that a label set
  // that grows over a process's life does not grow the scrape.
  void Remove(const Labels& labels) {
    std::vector<std::string> label_values = ValuesInOrder(labels);
    absl::MutexLock lock(&mu_);
    series_.erase(label_values);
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
  [[noreturn]] void Die(const char* what, const std::string& label) const {
    std::fprintf(stderr, "metrics: family \"%s\" %s label \"%s\"\n",
                 name_.c_str(), what, label.c_str());
    std::abort();
  }

  // `labels`' values in label_names_ order, the key of series_.
  std::vector<std::string> ValuesInOrder(const Labels& labels) const {
    for (const auto& [label, value] : labels) {
      bool known = false;
      for (const std::string& name : label_names_) known |= name == label;
      if (!known) Die("has no", label);
    }
    std::vector<std::string> values;
    values.reserve(label_names_.size());
    for (const std::string& name : label_names_) {
      auto it = labels.find(name);
      if (it == labels.end()) Die("needs a value for", name);
      values.push_back(it->second);
    }
    return values;
  }

  const std::string name_;
  const std::string help_;
  const std::vector<std::string> label_names_;
  mutable absl::Mutex mu_;
  // Keyed by label values in label_names_ order, and ordered, so that the
  // exposition is stable.
  std::map<std::vector<std::string>, std::unique_ptr<T>> series_
      ABSL_GUARDED_BY(mu_);
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_FAMILY_H_

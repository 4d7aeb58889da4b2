// Registry: owns the metric families of one process and collects them,
// sorted by name, for exposition. Families are registered once at start-up,
// through a Builder (metrics/builder.h), and live as long as the registry;
// names and label names are checked then (a bad or duplicate name is a
// programming error and aborts).
// Thread-safe: every method may be called from any thread.
#ifndef GCVLA_METRICS_REGISTRY_H_
#define GCVLA_METRICS_REGISTRY_H_

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "metrics/counter.h"
#include "metrics/family.h"
#include "metrics/gauge.h"
#include "metrics/histogram.h"
#include "metrics/snapshot.h"

namespace gcvla {
namespace metrics {

template <typename T>
class Builder;

class Registry {
 public:
  Registry() = default;
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;

  // Every family, sorted by name, each series sorted by label values.
  std::vector<FamilySnapshot> Collect() const;

  // [a-zA-Z_:][a-zA-Z0-9_:]*, and for label names no ':' and no "__" prefix.
  static bool ValidMetricName(const std::string& name);
  static bool ValidLabelName(const std::string& name);

 private:
  // Families are added through BuildCounter() / BuildGauge() /
  // BuildHistogram() (metrics/builder.h) only.
  template <typename T>
  friend class Builder;
  template <typename T>
  Family<T>& Register(const std::string& name, const std::string& help,
                      const std::vector<std::string>& label_names);

  mutable absl::Mutex mu_;
  std::map<std::string, std::unique_ptr<Collectable>> families_
      ABSL_GUARDED_BY(mu_);
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_REGISTRY_H_

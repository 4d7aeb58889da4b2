// Builder<T>: the one way to add a metric family to a Registry, by named
// parts, e.g.
//   Family<Counter>& requests = BuildCounter()
//       .Name("app_requests_total").Help("Requests.")
//       .LabelNames({"rpc", "code"}).Register(registry);
// A value type: it owns copies of the parts until Register(), which checks
// them (a bad name aborts, see Registry). Not shared between threads.
#ifndef GCVLA_METRICS_BUILDER_H_
#define GCVLA_METRICS_BUILDER_H_

#include <string>
#include <utility>
#include <vector>

#include "metrics/counter.h"
#include "metrics/family.h"
#include "metrics/gauge.h"
#include "metrics/histogram.h"
#include "metrics/registry.h"

namespace gcvla {
namespace metrics {

template <typename T>
class Builder {
 public:
  // [a-zA-Z_:][a-zA-Z0-9_:]*; required.
  Builder& Name(std::string name) {
    name_ = std::move(name);
    return *this;
  }
  // The `# HELP` text; may be empty.
  Builder& Help(std::string help) {
    help_ = std::move(help);
    return *this;
  }
  // The names every series' labels must have, in exposition order; none by
  // default. A histogram's may not include "le".
  Builder& LabelNames(std::vector<std::string> label_names) {
    label_names_ = std::move(label_names);
    return *this;
  }

  // Adds the family to `registry`, which owns it; the reference stays valid
  // as long as the registry lives.
  Family<T>& Register(Registry& registry) const {
    return registry.Register<T>(name_, help_, label_names_);
  }

 private:
  std::string name_;
  std::string help_;
  std::vector<std::string> label_names_;
};

inline Builder<Counter> BuildCounter() { return {}; }
inline Builder<Gauge> BuildGauge() { return {}; }
// Every series of a histogram family should use the same bounds.
inline Builder<Histogram> BuildHistogram() { return {}; }

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_BUILDER_H_

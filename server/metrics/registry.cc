#include "server/metrics/registry.h"

#include <cstdio>
#include <cstdlib>
#include <utility>

namespace gcvla {
namespace metrics {
namespace {

bool IsNameStart(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || c == '_';
}
bool IsDigit(char c) { return c >= '0' && c <= '9'; }

[[noreturn]] void Die(const std::string& what, const std::string& name) {
  std::fprintf(stderr, "metrics: %s: \"%s\"\n", what.c_str(), name.c_str());
  std::abort();
}

}  // namespace

bool Registry::ValidMetricName(const std::string& name) {
  if (name.empty() || !(IsNameStart(name[0]) || name[0] == ':')) return false;
  for (char c : name) {
    if (!(IsNameStart(c) || IsDigit(c) || c == ':')) return false;
  }
  return true;
}

bool Registry::ValidLabelName(const std::string& name) {
  if (name.empty() || !IsNameStart(name[0])) return false;
  if (name.rfind("__", 0) == 0) return false;  // reserved for Prometheus
  for (char c : name) {
    if (!(IsNameStart(c) || IsDigit(c))) return false;
  }
  return true;
}

template <typename T>
Family<T>& Registry::Register(const std::string& name, const std::string& help,
                              const std::vector<std::string>& label_names) {
  if (!ValidMetricName(name)) Die("invalid metric name", name);
  for (const std::string& label : label_names) {
    if (!ValidLabelName(label) ||
        (T::kType == MetricType::kHistogram && label == "le")) {
      Die("invalid label name for " + name, label);
    }
  }
  auto family = std::make_unique<Family<T>>(name, help, label_names);
  Family<T>& result = *family;
  absl::MutexLock lock(&mu_);
  if (!families_.emplace(name, std::move(family)).second) {
    Die("metric registered twice", name);
  }
  return result;
}

Family<Counter>& Registry::AddCounter(
    const std::string& name, const std::string& help,
    const std::vector<std::string>& label_names) {
  return Register<Counter>(name, help, label_names);
}

Family<Gauge>& Registry::AddGauge(const std::string& name,
                                  const std::string& help,
                                  const std::vector<std::string>& label_names) {
  return Register<Gauge>(name, help, label_names);
}

Family<Histogram>& Registry::AddHistogram(
    const std::string& name, const std::string& help,
    const std::vector<std::string>& label_names) {
  return Register<Histogram>(name, help, label_names);
}

std::vector<FamilySnapshot> Registry::Collect() const {
  std::vector<FamilySnapshot> out;
  absl::MutexLock lock(&mu_);
  for (const auto& [name, family] : families_) out.push_back(family->Collect());
  return out;
}

}  // namespace metrics
}  // namespace gcvla

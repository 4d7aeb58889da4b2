#include "metrics/registry.h"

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
  for (size_t i = 0; i < label_names.size(); ++i) {
    const std::string& label = label_names[i];
    if (!ValidLabelName(label) ||
        (T::kType == MetricType::kHistogram && label == "le")) {
      Die("invalid label name for " + name, label);
    }
    for (size_t j = 0; j < i; ++j) {
      if (label_names[j] == label) Die("label named twice for " + name, label);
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

// The only instantiations: Builder<T>::Register() calls these.
template Family<Counter>& Registry::Register<Counter>(
    const std::string&, const std::string&, const std::vector<std::string>&);
template Family<Gauge>& Registry::Register<Gauge>(
    const std::string&, const std::string&, const std::vector<std::string>&);
template Family<Histogram>& Registry::Register<Histogram>(
    const std::string&, const std::string&, const std::vector<std::string>&);

std::vector<FamilySnapshot> Registry::Collect() const {
  std::vector<FamilySnapshot> out;
  absl::MutexLock lock(&mu_);
  for (const auto& [name, family] : families_) out.push_back(family->Collect());
  return out;
}

}  // namespace metrics
}  // namespace gcvla

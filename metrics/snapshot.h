// Plain values read out of a Registry at scrape time, for a text formatter.
// A snapshot is a copy: the metrics keep changing after it is taken.
#ifndef GCVLA_METRICS_SNAPSHOT_H_
#define GCVLA_METRICS_SNAPSHOT_H_

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace gcvla {
namespace metrics {

enum class MetricType { kCounter, kGauge, kHistogram };

// One series (one set of label values) of a family.
struct SeriesSnapshot {
  std::vector<std::string> label_values;  // in the family's label order
  double value = 0.0;                     // counters and gauges
  // Histograms: (upper bound, cumulative count) per explicit bucket, without
  // +Inf; `count` is the +Inf bucket.
  std::vector<std::pair<double, uint64_t>> buckets;
  uint64_t count = 0;
  double sum = 0.0;
};

struct FamilySnapshot {
  std::string name;
  std::string help;
  MetricType type = MetricType::kCounter;
  std::vector<std::string> label_names;
  std::vector<SeriesSnapshot> series;  // sorted by label values
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_SNAPSHOT_H_

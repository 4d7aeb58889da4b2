// ModelMetricsPublisher: the per-model /metrics series of a ModelTable (not
// owned): versions by state and queue depth per model (PublishMetrics), and
// the server-wide aggregates over every loaded version (and, for the stats,
// those unloaded before). Reads the table under its shared lock; holds no
// state of its own. Thread-safety: any thread, any time.
#ifndef GCVLA_SERVER_MODEL_METRICS_PUBLISHER_H_
#define GCVLA_SERVER_MODEL_METRICS_PUBLISHER_H_

#include <cstddef>

#include "absl/time/time.h"
#include "server/act_task.h"
#include "server/model_table.h"
#include "server/server_metrics.h"

namespace gcvla {

class ModelMetricsPublisher {
 public:
  // Neither is owned; both must outlive the publisher.
  ModelMetricsPublisher(const ModelTable* table, ServerMetrics* metrics)
      : table_(*table), metrics_(metrics) {}

  // Sets the per-model gauges (queue depth, versions by state).
  void PublishMetrics() const;
  // Over every loaded version (and, for stats, those unloaded before).
  size_t queue_depth() const;
  absl::Time oldest_in_flight_batch_start() const;
  ActScheduler::Stats scheduler_stats() const;

 private:
  const ModelTable& table_;
  ServerMetrics* const metrics_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_METRICS_PUBLISHER_H_

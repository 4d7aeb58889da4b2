#include "server/model_metrics_publisher.h"

#include <algorithm>

#include "proto/enum_names.h"

namespace gcvla {

size_t ModelMetricsPublisher::queue_depth() const {
  absl::ReaderMutexLock lock(&table_.mu());
  size_t depth = 0;
  for (const auto& [name, model] : table_.models()) {
    for (const auto& [version, v] : model.versions) {
      if (v.served) depth += v.served->queue().queue_depth();
    }
  }
  return depth;
}

absl::Time ModelMetricsPublisher::oldest_in_flight_batch_start() const {
  absl::ReaderMutexLock lock(&table_.mu());
  absl::Time oldest = absl::InfiniteFuture();
  for (const auto& [name, model] : table_.models()) {
    for (const auto& [version, v] : model.versions) {
      if (v.served) {
        oldest =
            std::min(oldest, v.served->queue().oldest_in_flight_batch_start());
      }
    }
  }
  return oldest;
}

ActScheduler::Stats ModelMetricsPublisher::scheduler_stats() const {
  absl::ReaderMutexLock lock(&table_.mu());
  ActScheduler::Stats total = table_.unloaded_stats();
  for (const auto& [name, model] : table_.models()) {
    for (const auto& [version, v] : model.versions) {
      if (v.served) AddStats(&total, v.served->queue().stats());
    }
  }
  return total;
}

void ModelMetricsPublisher::PublishMetrics() const {
  absl::ReaderMutexLock lock(&table_.mu());
  static constexpr v1::ModelVersionState kStates[] = {
      v1::MODEL_VERSION_STATE_LOADING, v1::MODEL_VERSION_STATE_WARMING,
      v1::MODEL_VERSION_STATE_SERVING, v1::MODEL_VERSION_STATE_RETIRED,
      v1::MODEL_VERSION_STATE_FAILED};
  for (const auto& [name, model] : table_.models()) {
    for (v1::ModelVersionState state : kStates) {
      int count = 0;
      for (const auto& [version, v] : model.versions) {
        count += v.state == state;
      }
      metrics_->SetModelVersionCount(name, WireName(state), count);
    }
    size_t depth = 0;
    for (const auto& [version, v] : model.versions) {
      if (v.served) depth += v.served->queue().queue_depth();
    }
    model.series->queue_depth->Set(static_cast<double>(depth));
  }
}

}  // namespace gcvla

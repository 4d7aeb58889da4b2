#include "server/model_runner.h"

#include <algorithm>
#include <utility>

namespace gcvla {

std::vector<absl::StatusOr<ActResult>> ModelRunner::Compute(
    std::vector<ActInput>& inputs) {
  rows_computed_ += inputs.size();
  absl::StatusOr<std::vector<ActResult>> batched = model_->Act(inputs);
  std::vector<absl::StatusOr<ActResult>> results;
  if (batched.ok()) {
    for (ActResult& r : *batched) results.push_back(std::move(r));
    return results;
  }
  if (inputs.size() == 1) return {batched.status()};
  // Some row was refused: run each alone so only that row fails.
  for (ActInput& input : inputs) {
    absl::StatusOr<std::vector<ActResult>> alone =
        model_->Act(absl::MakeConstSpan(&input, 1));
    if (alone.ok()) {
      results.push_back(std::move((*alone)[0]));
    } else {
      results.push_back(alone.status());
    }
  }
  return results;
}

void ModelRunner::RunBatch(std::vector<std::unique_ptr<ActTask>> batch) {
  BatchTiming timing;
  timing.batch_start = absl::Now();
  timing.batch_size = static_cast<int>(batch.size());
  // Move the inputs out for one contiguous Act call, and back afterwards
  // (the response encoder reads which views were present).
  std::vector<ActInput> inputs;
  inputs.reserve(batch.size());
  for (auto& task : batch) inputs.push_back(std::move(task->request().input));
  std::vector<absl::StatusOr<ActResult>> results = Compute(inputs);
  timing.compute = absl::Now() - timing.batch_start;
  if (metrics_ != nullptr) RecordBatch(batch, results, timing);
  for (size_t i = 0; i < batch.size(); ++i) {
    batch[i]->request().input = std::move(inputs[i]);
    batch[i]->Complete(std::move(results[i]), timing);
  }
}

void ModelRunner::RecordBatch(
    const std::vector<std::unique_ptr<ActTask>>& batch,
    const std::vector<absl::StatusOr<ActResult>>& results,
    const BatchTiming& timing) const {
  metrics_->compute_seconds.Observe(absl::ToDoubleSeconds(timing.compute));
  metrics_->batch_size.Observe(timing.batch_size);
  for (size_t i = 0; i < batch.size(); ++i) {
    metrics_->queue_wait_seconds.Observe(
        absl::ToDoubleSeconds(timing.batch_start - batch[i]->enqueue_time()));
    if (!results[i].ok()) continue;
    const ActResult& r = *results[i];
    if (r.router_decision) metrics_->gcrf_interventions_total.Increment();
    if (r.mu_selected) metrics_->gcrf_selections_total.Increment();
    metrics_->gcrf_correction_inf_norm.Observe(r.correction_inf_norm);
    metrics_->gc_valid_slots.Observe(static_cast<double>(
        std::count(r.gc_slot_valid.begin(), r.gc_slot_valid.end(), true)));
  }
}

}  // namespace gcvla

#include "server/model_runner.h"

#include <algorithm>
#include <cstdio>
#include <exception>
#include <new>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/output_check.h"

namespace gcvla {

std::vector<absl::StatusOr<ActResult>> ModelRunner::Compute(
    const std::vector<ActInput>& inputs) {
  absl::Status failure;
  try {
    std::vector<absl::StatusOr<ActResult>> results = model_->Act(inputs);
    if (results.size() == inputs.size()) return results;
    failure = absl::InternalError(
        absl::StrCat("model answered ", results.size(), " rows for a batch of ",
                     inputs.size()));
  } catch (const std::bad_alloc&) {
    failure = absl::InternalError(
        absl::StrCat("model ran out of memory for a batch of ", inputs.size()));
  } catch (const std::exception& e) {
    failure = absl::InternalError(
        absl::StrCat("model computation failed: ", e.what()));
  }
  return std::vector<absl::StatusOr<ActResult>>(inputs.size(), failure);
}

void ModelRunner::RefuseInvalidOutputs(
    std::vector<absl::StatusOr<ActResult>>& results) const {
  for (absl::StatusOr<ActResult>& result : results) {
    if (!result.ok()) continue;
    OutputCheck check = CheckModelOutput(*result, model_->config());
    if (check.status.ok()) continue;
    if (series_ != nullptr) {
      series_->invalid_model_outputs_total[static_cast<int>(check.part)]
          ->Increment();
    }
    result = std::move(check.status);
  }
}

void ModelRunner::RunBatch(std::vector<std::unique_ptr<ActTask>> batch) {
  BatchTiming timing;
  timing.batch_start = absl::Now();
  timing.batch_size = static_cast<int>(batch.size());
  // Move the inputs out for one contiguous Act call, and back afterwards
  // (the response encoder reads which views were present).
  // Whatever throws here (an allocation while assembling or splitting the
  // batch, a response that cannot be encoded) completes every task not yet
  // completed with INTERNAL: no exception leaves a model worker.
  size_t completed = 0;
  try {
    std::vector<ActInput> inputs;
    inputs.reserve(batch.size());
    for (auto& task : batch) inputs.push_back(std::move(task->request().input));
    std::vector<absl::StatusOr<ActResult>> results = Compute(inputs);
    timing.compute = absl::Now() - timing.batch_start;
    RefuseInvalidOutputs(results);
    if (rollout_log_ != nullptr) LogRollouts(batch, inputs, results);
    if (series_ != nullptr) RecordBatch(batch, results, timing);
    for (; completed < batch.size(); ++completed) {
      batch[completed]->request().input = std::move(inputs[completed]);
      batch[completed]->Complete(std::move(results[completed]), timing);
    }
  } catch (const std::exception& e) {
    const absl::Status failure = absl::InternalError(
        absl::StrCat("serving the batch failed: ", e.what()));
    for (; completed < batch.size(); ++completed) {
      batch[completed]->Complete(failure, timing);
    }
  }
}

void ModelRunner::LogRollouts(
    const std::vector<std::unique_ptr<ActTask>>& batch,
    const std::vector<ActInput>& inputs,
    const std::vector<absl::StatusOr<ActResult>>& results) const {
  std::vector<RolloutStep> steps;
  for (size_t i = 0; i < batch.size(); ++i) {
    if (!results[i].ok()) continue;
    const DecodedRequest& request = batch[i]->request();
    steps.push_back({request.tenant, request.episode_id, request.step,
                     inputs[i].options.gcrf_mode,
                     inputs[i].options.latent_sigma, &*results[i]});
  }
  // RESOURCE_EXHAUSTED (the writer is behind) is counted by the log.
  rollout_log_->AppendSteps(steps).IgnoreError();
}

void ModelRunner::RecordBatch(
    const std::vector<std::unique_ptr<ActTask>>& batch,
    const std::vector<absl::StatusOr<ActResult>>& results,
    const BatchTiming& timing) const {
  series_->compute_seconds->Observe(absl::ToDoubleSeconds(timing.compute));
  series_->batch_size->Observe(timing.batch_size);
  for (size_t i = 0; i < batch.size(); ++i) {
    series_->queue_wait_seconds->Observe(
        absl::ToDoubleSeconds(timing.batch_start - batch[i]->enqueue_time()));
    if (!results[i].ok()) continue;
    const ActResult& r = *results[i];
    if (r.router_decision) series_->gcrf_router_decisions_total->Increment();
    if (r.intervened) series_->gcrf_interventions_total->Increment();
    if (r.mu_selected) series_->gcrf_selections_total->Increment();
    series_->gcrf_correction_inf_norm->Observe(r.correction_inf_norm);
    series_->gc_valid_slots->Observe(static_cast<double>(
        std::count(r.gc_slot_valid.begin(), r.gc_slot_valid.end(), true)));
  }
}

}  // namespace gcvla

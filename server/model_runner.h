// ModelRunner: the BatchRunner that runs closed batches of ActTasks through
// PolicyModel::Act, once per batch, and completes each task with its own row:
// a row the model refuses fails alone. A model that throws, or answers with
// the wrong number of rows, fails the batch's rows with INTERNAL and the
// server goes on; so does anything else that throws while the batch is
// served. A row answered with non-finite or out-of-contract values
// (CheckModelOutput) fails alone with INTERNAL. Records per batch (compute
// time, size) and per row (queue wait, GCRF decisions, valid GC slots) in
// ServerMetrics, and each answered row in the Stage-4 RolloutLog when one is
// given (queued: the log's own thread writes it, so the disk never holds a
// batch up). Called on scheduler worker threads (several at once when
// num_workers > 1); it holds no state, and the metrics and the log are
// thread-safe.
#ifndef GCVLA_SERVER_MODEL_RUNNER_H_
#define GCVLA_SERVER_MODEL_RUNNER_H_

#include <atomic>
#include <memory>
#include <vector>

#include "models/policy_model.h"
#include "scheduler/batch_runner.h"
#include "server/act_task.h"
#include "server/rollout_log.h"
#include "server/server_metrics.h"

namespace gcvla {

class ModelRunner : public BatchRunner<ActTask> {
 public:
  struct Options {
    // Where the model's batches and rows are recorded; not owned, must
    // outlive the runner. Null records nothing.
    ModelSeries* series = nullptr;
    // Where each computed row is recorded for Stage 4; not owned. Null:
    // no rollout log.
    RolloutLog* rollout_log = nullptr;
  };

  // `model` is not owned and must outlive the runner.
  ModelRunner(PolicyModel* model, const Options& options)
      : model_(model),
        series_(options.series),
        rollout_log_(options.rollout_log) {}

  void RunBatch(std::vector<std::unique_ptr<ActTask>> batch) override;

 private:
  std::vector<absl::StatusOr<ActResult>> Compute(
      const std::vector<ActInput>& inputs);
  // Replaces each answer CheckModelOutput() refuses with its INTERNAL error.
  void RefuseInvalidOutputs(
      std::vector<absl::StatusOr<ActResult>>& results) const;
  // One rollout record per answered row, queued; what the log cannot take
  // or write it counts, and it is never the request's failure.
  void LogRollouts(const std::vector<std::unique_ptr<ActTask>>& batch,
                   const std::vector<ActInput>& inputs,
                   const std::vector<absl::StatusOr<ActResult>>& results) const;
  void RecordBatch(const std::vector<std::unique_ptr<ActTask>>& batch,
                   const std::vector<absl::StatusOr<ActResult>>& results,
                   const BatchTiming& timing) const;

  PolicyModel* const model_;
  ModelSeries* const series_;
  RolloutLog* const rollout_log_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_RUNNER_H_

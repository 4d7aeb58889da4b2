// ActTask: one decoded ActRequest waiting in the server's
// SharedBatchScheduler (ActScheduler) for its batch. Owns the decoded request
// and the completion callback that finishes the RPC; that callback runs exactly
// once, from the scheduler (Reject) or from the ModelRunner, on a worker
// thread.
#ifndef GCVLA_SERVER_ACT_TASK_H_
#define GCVLA_SERVER_ACT_TASK_H_

#include <functional>
#include <string>
#include <utility>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "models/act_types.h"
#include "scheduler/batch_task.h"
#include "scheduler/shared_batch_scheduler.h"
#include "server/request_decoder.h"

namespace gcvla {

// How the batch a task ran in went, for the response's timing.
struct BatchTiming {
  absl::Time batch_start = absl::InfinitePast();
  absl::Duration compute = absl::ZeroDuration();
  int batch_size = 0;
};

class ActTask : public BatchTask {
 public:
  // Gets the task itself, for the decoded request and its enqueue time.
  using Done = std::function<void(const ActTask&, absl::StatusOr<ActResult>,
                                  const BatchTiming&)>;

  ActTask(DecodedRequest request, absl::Time deadline, Priority priority,
          std::function<bool()> is_cancelled, Done done)
      : request_(std::move(request)),
        deadline_(deadline),
        priority_(priority),
        is_cancelled_(std::move(is_cancelled)),
        done_(std::move(done)) {}

  absl::Time deadline() const override { return deadline_; }
  Priority priority() const override { return priority_; }
  // The caller's, as the request carries it.
  const std::string& tenant() const override { return request_.tenant; }
  bool IsCancelled() const override { return is_cancelled_ && is_cancelled_(); }
  void Reject(absl::Status status) override { Complete(std::move(status), {}); }

  // Runs the callback; a second call (after a callback that threw) does
  // nothing, so the callback runs at most once.
  void Complete(absl::StatusOr<ActResult> result, const BatchTiming& timing) {
    if (!done_) return;
    Done done = std::move(done_);
    done_ = nullptr;
    done(*this, std::move(result), timing);
  }

  DecodedRequest& request() { return request_; }
  const DecodedRequest& request() const { return request_; }

 private:
  DecodedRequest request_;
  const absl::Time deadline_;
  const Priority priority_;
  const std::function<bool()> is_cancelled_;
  Done done_;
};

// The server's one scheduler: every served version has a queue in it.
using ActScheduler = SharedBatchScheduler<ActTask>;

}  // namespace gcvla

#endif  // GCVLA_SERVER_ACT_TASK_H_

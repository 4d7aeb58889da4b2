// RolloutLog: the opt-in Stage-4 rollout log (--rollout_log_dir). One step
// record per computed request (the GCRF context c_t, mu_theta(c_t), the
// latent z behind d_t, b_t, the router probability, Q(c, mu), Q(c, 0), the
// episode id and step) and one outcome record per ReportOutcome call, as
// JSON lines in shards of a directory; models/python/gcvla_ref/rollouts.py
// reads them and models/python/gcvla_ref/stage4.py trains the GCRF from
// them. tests/golden/rollout_log.json is the format, which this writer and
// that reader are both tested against.
//   DIR/rollouts-<UTC start, YYYYmmddTHHMMSSZ>-<pid>-<seq, 6 digits>.jsonl
// (a name some other writer holds is skipped: several logs, or replicas,
// may share one directory). Each append is written whole and flushed; a shard
// holds at most records_per_shard records, then the next one starts. A crash
// can cut the last line short, which the reader skips. Thread-safe: appends
// from any thread are serialized.
#ifndef GCVLA_SERVER_ROLLOUT_LOG_H_
#define GCVLA_SERVER_ROLLOUT_LOG_H_

#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/types/span.h"
#include "models/act_types.h"

namespace gcvla {

// One computed request, as the log records it; `result` is not owned.
struct RolloutStep {
  absl::string_view episode_id;
  int64_t step = 0;
  GcrfMode gcrf_mode = GcrfMode::kRouter;
  float latent_sigma = 0.f;
  const ActResult* result = nullptr;
};

class RolloutLog {
 public:
  struct Options {
    // Created (one level) if missing; the first shard is opened at once,
    // so a directory that cannot be written fails Open().
    std::string directory;
    // The served package's fingerprint, in every step record (set by the
    // server, not a flag).
    std::string fingerprint;
    // At least 1.
    int64_t records_per_shard = 10000;
    // > 0: collection mode, every request samples its residual latent
    // z = mu + latent_sigma * eps instead of the value-guided selection
    // (ActOptions::latent_sigma); needs `directory`. Finite, at least 0.
    float latent_sigma = 0.f;

    // INVALID_ARGUMENT naming the flag: a bad latent_sigma, or one > 0
    // without a directory to record what it samples.
    absl::Status Validate() const;
  };

  // INVALID_ARGUMENT / FAILED_PRECONDITION naming --rollout_log_dir and the
  // path when the directory cannot be made or written.
  static absl::StatusOr<std::unique_ptr<RolloutLog>> Open(
      const Options& options);
  ~RolloutLog();

  RolloutLog(const RolloutLog&) = delete;
  RolloutLog& operator=(const RolloutLog&) = delete;

  // One line per step, written and flushed together. On a failed write the
  // error is returned (the caller counts it) and the next append starts a
  // new shard.
  absl::Status AppendSteps(absl::Span<const RolloutStep> steps);
  absl::Status AppendOutcome(absl::string_view episode_id, bool success);

  // The shard being written; empty after a failed write until the next
  // append opens one.
  std::string current_shard() const;
  // The latent_sigma every request gets while this log records.
  float latent_sigma() const { return options_.latent_sigma; }

 private:
  explicit RolloutLog(const Options& options);

  absl::Status Write(const std::string& lines, int64_t records);
  absl::Status OpenNextShard() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void CloseShard() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const Options options_;
  const std::string name_prefix_;  // DIR/rollouts-<start>-<pid>-
  mutable absl::Mutex mu_;
  std::FILE* shard_ ABSL_GUARDED_BY(mu_) = nullptr;
  std::string shard_path_ ABSL_GUARDED_BY(mu_);
  int64_t shard_records_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t next_shard_ ABSL_GUARDED_BY(mu_) = 0;
};

// The step record of `step` (no trailing newline); exposed for tests.
std::string RolloutStepRecord(const RolloutStep& step,
                              absl::string_view fingerprint,
                              int64_t time_unix_us);
std::string RolloutOutcomeRecord(absl::string_view episode_id, bool success,
                                 int64_t time_unix_us);

}  // namespace gcvla

#endif  // GCVLA_SERVER_ROLLOUT_LOG_H_

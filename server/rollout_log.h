// RolloutLog: the opt-in Stage-4 rollout log (--rollout_log_dir). One step
// record per computed request (the GCRF context c_t, mu_theta(c_t), the
// latent z behind d_t, b_t, the router probability, Q(c, mu), Q(c, 0), the
// tenant, episode id and step) and one outcome record per ReportOutcome
// call, as JSON lines in shards of a directory;
// models/python/gcvla_ref/rollouts.py reads them and
// models/python/gcvla_ref/stage4.py trains the GCRF from them.
// tests/golden/rollout_log.json is the format, which this writer and that
// reader are both tested against.
//   DIR/rollouts-<UTC start, YYYYmmddTHHMMSSZ>-<pid>-<seq, 6 digits>.jsonl
// (a name some other writer holds is skipped: several logs, or replicas,
// may share one directory).
// Appends never wait on the disk: they format the records and queue them
// (at most max_queued_records; beyond, they are dropped and counted) for
// the log's own writer thread, which writes and flushes them, so a slow or
// full disk never blocks a model worker's batch nor a served request. A
// shard holds at most records_per_shard records and shard_max_bytes bytes,
// then the next one starts; before a new shard is begun the directory's
// shards (every writer's) are trimmed, oldest first, to directory_max_bytes
// in all. Records that cannot be written (a full disk, the bound) are
// dropped and counted (Counters, stats()). A crash can cut the last line
// short, which the reader skips. Thread-safe: appends from any thread.
#ifndef GCVLA_SERVER_ROLLOUT_LOG_H_
#define GCVLA_SERVER_ROLLOUT_LOG_H_

#include <sys/types.h>

#include <array>
#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/types/span.h"
#include "metrics/counter.h"
#include "models/act_types.h"

namespace gcvla {

// One computed request, as the log records it; `result` is not owned.
struct RolloutStep {
  // Who ran it: the caller's tenant (server/auth_tokens.h).
  absl::string_view tenant;
  absl::string_view episode_id;
  int64_t step = 0;
  GcrfMode gcrf_mode = GcrfMode::kRouter;
  float latent_sigma = 0.f;
  const ActResult* result = nullptr;
};

class RolloutLog {
 public:
  // Smallest shard_max_bytes: a few records.
  static constexpr int64_t kMinShardBytes = 4096;

  struct Options {
    // Created (one level) if missing; the first shard is opened at once,
    // so a directory that cannot be written fails Open().
    std::string directory;
    // The served package's fingerprint, in every step record (set by the
    // server, not a flag).
    std::string fingerprint;
    // At least 1.
    int64_t records_per_shard = 10000;
    // A shard ends before it would pass this many bytes (a longer batch of
    // records gets a shard of its own). At least kMinShardBytes
    // (--rollout_log_shard_bytes).
    int64_t shard_max_bytes = int64_t{64} << 20;
    // All the shards of the directory together, every writer's: the
    // oldest are removed to keep under it when a shard begins. At least
    // shard_max_bytes (--rollout_log_max_bytes).
    int64_t directory_max_bytes = int64_t{1} << 30;
    // Records queued for the writer thread at most; beyond, an append is
    // dropped (counted). At least 1.
    int64_t max_queued_records = 8192;
    // > 0: collection mode, every request samples its residual latent
    // z = mu + latent_sigma * eps instead of the value-guided selection
    // (ActOptions::latent_sigma); needs `directory`. Finite, at least 0.
    float latent_sigma = 0.f;
    // How the writer thread writes a shard's bytes: ::write by default;
    // tests make it fail (a full disk).
    std::function<ssize_t(int fd, const void* data, size_t size)> write_fn;

    // INVALID_ARGUMENT naming the flag: a bad latent_sigma, or one > 0
    // without a directory to record what it samples, or a bound out of
    // range.
    absl::Status Validate() const;
  };

  // Why records were lost.
  enum class Drop : int {
    kQueueFull = 0,    // the writer thread was behind by max_queued_records
    kWriteFailed = 1,  // the disk refused them (full, I/O error)
    kOverBound = 2,    // directory_max_bytes left no room even after trimming
  };
  static constexpr int kNumDrops = 3;
  static const char* DropName(Drop drop);

  // Where the writer counts what it does; any may be null.
  struct Counters {
    metrics::Counter* step_records = nullptr;     // written
    metrics::Counter* outcome_records = nullptr;  // written
    metrics::Counter* write_errors = nullptr;     // failed writes
    std::array<metrics::Counter*, kNumDrops> dropped_records{};
    metrics::Counter* shards_removed = nullptr;  // trimmed to the bound
  };

  // The same counts, for tests and logs.
  struct Stats {
    int64_t step_records = 0;
    int64_t outcome_records = 0;
    int64_t write_errors = 0;
    std::array<int64_t, kNumDrops> dropped_records{};
    int64_t shards_removed = 0;
  };

  // INVALID_ARGUMENT / FAILED_PRECONDITION naming --rollout_log_dir and the
  // path when the directory cannot be made or written.
  static absl::StatusOr<std::unique_ptr<RolloutLog>> Open(
      const Options& options, const Counters& counters);
  static absl::StatusOr<std::unique_ptr<RolloutLog>> Open(
      const Options& options) {
    return Open(options, Counters());
  }
  // Writes what is queued, then stops the writer thread.
  ~RolloutLog();

  RolloutLog(const RolloutLog&) = delete;
  RolloutLog& operator=(const RolloutLog&) = delete;

  // Queues one line per step, written and flushed together. OK when
  // queued; RESOURCE_EXHAUSTED (and counted as dropped) when the queue is
  // full. A write that fails later is counted, not returned.
  absl::Status AppendSteps(absl::Span<const RolloutStep> steps);
  absl::Status AppendOutcome(absl::string_view tenant,
                             absl::string_view episode_id, bool success);

  // Waits until everything queued before the call is written or dropped.
  void Flush();

  // The shard being written; empty after a failed write until the next
  // write opens one.
  std::string current_shard() const;
  Stats stats() const;
  // The latent_sigma every request gets while this log records.
  float latent_sigma() const { return options_.latent_sigma; }

 private:
  // Records queued together: written together or dropped together.
  struct Chunk {
    std::string lines;
    int64_t records = 0;
    bool outcome = false;
  };

  RolloutLog(const Options& options, const Counters& counters);

  absl::Status Enqueue(Chunk chunk);
  void WriterLoop();
  // Writes one chunk to the current shard, beginning one if needed.
  void WriteChunk(const Chunk& chunk) ABSL_EXCLUSIVE_LOCKS_REQUIRED(io_mu_);
  // Whether the current shard can take `chunk`; false when there is none,
  // it is full, or it is gone (removed by another writer's trimming).
  bool ShardHasRoom(const Chunk& chunk) ABSL_EXCLUSIVE_LOCKS_REQUIRED(io_mu_);
  // Removes the directory's oldest shards (never the current one) until
  // `incoming` more bytes fit directory_max_bytes; false if they cannot.
  bool TrimDirectory(int64_t incoming) ABSL_EXCLUSIVE_LOCKS_REQUIRED(io_mu_);
  absl::Status OpenNextShard() ABSL_EXCLUSIVE_LOCKS_REQUIRED(io_mu_);
  void CloseShard() ABSL_EXCLUSIVE_LOCKS_REQUIRED(io_mu_);
  void CountDrop(Drop drop, int64_t records);
  void ReportWriteError(const absl::Status& error)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(io_mu_);

  const Options options_;
  const Counters counters_;
  const std::string name_prefix_;  // DIR/rollouts-<start>-<pid>-

  // The queue: appends (any thread) and the writer thread. Never held
  // while writing.
  mutable absl::Mutex queue_mu_;
  std::deque<Chunk> queue_ ABSL_GUARDED_BY(queue_mu_);
  int64_t queued_records_ ABSL_GUARDED_BY(queue_mu_) = 0;
  int64_t enqueued_ ABSL_GUARDED_BY(queue_mu_) = 0;  // chunks ever queued
  int64_t done_ ABSL_GUARDED_BY(queue_mu_) = 0;      // ... written or dropped
  bool stopping_ ABSL_GUARDED_BY(queue_mu_) = false;

  // The shard: the writer thread (and Open, before it starts).
  mutable absl::Mutex io_mu_;
  int fd_ ABSL_GUARDED_BY(io_mu_) = -1;
  std::string shard_path_ ABSL_GUARDED_BY(io_mu_);
  int64_t shard_records_ ABSL_GUARDED_BY(io_mu_) = 0;
  int64_t shard_bytes_ ABSL_GUARDED_BY(io_mu_) = 0;
  int64_t next_shard_ ABSL_GUARDED_BY(io_mu_) = 0;
  bool failing_ ABSL_GUARDED_BY(io_mu_) = false;  // said once until a write

  std::atomic<int64_t> step_records_{0};
  std::atomic<int64_t> outcome_records_{0};
  std::atomic<int64_t> write_errors_{0};
  std::array<std::atomic<int64_t>, kNumDrops> dropped_{};
  std::atomic<int64_t> shards_removed_{0};

  std::thread writer_;
};

// The step record of `step` (no trailing newline); exposed for tests.
std::string RolloutStepRecord(const RolloutStep& step,
                              absl::string_view fingerprint,
                              int64_t time_unix_us);
std::string RolloutOutcomeRecord(absl::string_view tenant,
                                 absl::string_view episode_id, bool success,
                                 int64_t time_unix_us);

}  // namespace gcvla

#endif  // GCVLA_SERVER_ROLLOUT_LOG_H_

#include "server/rollout_log.h"

#include <dirent.h>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <optional>
#include <tuple>
#include <utility>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace gcvla {
namespace {

const char* GcrfModeName(GcrfMode mode) {
  switch (mode) {
    case GcrfMode::kRouter:
      return "router";
    case GcrfMode::kOff:
      return "off";
    case GcrfMode::kForcedOn:
      return "forced_on";
  }
  return "router";
}

// A JSON string. Episode ids and fingerprints are valid UTF-8 (proto3
// strings); quotes, backslashes and control bytes are escaped.
void AppendJsonString(absl::string_view text, std::string* out) {
  out->push_back('"');
  for (char c : text) {
    if (c == '"' || c == '\\') {
      out->push_back('\\');
      out->push_back(c);
    } else if (static_cast<unsigned char>(c) < 0x20) {
      absl::StrAppendFormat(out, "\\u%04x", static_cast<unsigned char>(c));
    } else {
      out->push_back(c);
    }
  }
  out->push_back('"');
}

// Shortest-enough float text that reads back to the same float (9
// significant digits); null for a non-finite value, which JSON lacks.
void AppendFloat(float value, std::string* out) {
  if (!std::isfinite(value)) {
    out->append("null");
    return;
  }
  absl::StrAppendFormat(out, "%.9g", value);
}

void AppendFloats(const std::vector<float>& values, std::string* out) {
  out->push_back('[');
  for (size_t i = 0; i < values.size(); ++i) {
    if (i > 0) out->push_back(',');
    AppendFloat(values[i], out);
  }
  out->push_back(']');
}

const char* Bool(bool b) { return b ? "true" : "false"; }

// A shard of the directory (any writer's) and its size.
struct ShardFile {
  std::tuple<std::string, int64_t, int64_t> order;  // (time, pid, seq)
  std::string path;
  int64_t bytes = 0;
};

bool AllDigits(absl::string_view text) {
  return !text.empty() && std::all_of(text.begin(), text.end(), [](char c) {
    return c >= '0' && c <= '9';
  });
}

// rollouts-<YYYYmmddTHHMMSSZ>-<pid>-<6-digit seq>.jsonl, as the reader
// (gcvla_ref/rollouts.py) takes shard names, into its reading order.
std::optional<std::tuple<std::string, int64_t, int64_t>> ShardOrder(
    absl::string_view name) {
  if (!absl::ConsumePrefix(&name, "rollouts-") ||
      !absl::ConsumeSuffix(&name, ".jsonl")) {
    return std::nullopt;
  }
  const std::vector<absl::string_view> parts = absl::StrSplit(name, '-');
  if (parts.size() != 3 || parts[0].size() != 16 || parts[0][8] != 'T' ||
      parts[0][15] != 'Z' || !AllDigits(parts[0].substr(0, 8)) ||
      !AllDigits(parts[0].substr(9, 6)) || !AllDigits(parts[1]) ||
      parts[1].size() > 18 || parts[2].size() != 6 || !AllDigits(parts[2])) {
    return std::nullopt;
  }
  int64_t pid = 0, seq = 0;
  if (!absl::SimpleAtoi(parts[1], &pid) || !absl::SimpleAtoi(parts[2], &seq)) {
    return std::nullopt;
  }
  return std::make_tuple(std::string(parts[0]), pid, seq);
}

// The directory's shards, oldest (in reading order) first; regular files
// only, sizes by lstat.
std::vector<ShardFile> ListShards(const std::string& directory) {
  std::vector<ShardFile> shards;
  DIR* dir = opendir(directory.c_str());
  if (dir == nullptr) return shards;
  while (const dirent* entry = readdir(dir)) {
    std::optional<std::tuple<std::string, int64_t, int64_t>> order =
        ShardOrder(entry->d_name);
    if (!order.has_value()) continue;
    ShardFile shard{*std::move(order),
                    absl::StrCat(directory, "/", entry->d_name)};
    struct stat st;
    if (lstat(shard.path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) continue;
    shard.bytes = static_cast<int64_t>(st.st_size);
    shards.push_back(std::move(shard));
  }
  closedir(dir);
  std::sort(
      shards.begin(), shards.end(),
      [](const ShardFile& a, const ShardFile& b) { return a.order < b.order; });
  return shards;
}

}  // namespace

std::string RolloutStepRecord(const RolloutStep& step,
                              absl::string_view fingerprint,
                              int64_t time_unix_us) {
  const ActResult& r = *step.result;
  std::string out = R"({"kind":"step","tenant":)";
  AppendJsonString(step.tenant, &out);
  out.append(R"(,"episode_id":)");
  AppendJsonString(step.episode_id, &out);
  absl::StrAppend(&out, R"(,"step":)", step.step, R"(,"fingerprint":)");
  AppendJsonString(fingerprint, &out);
  absl::StrAppend(&out, R"(,"gcrf_mode":")", GcrfModeName(step.gcrf_mode),
                  R"(","sigma":)");
  AppendFloat(step.latent_sigma, &out);
  out.append(R"(,"context":)");
  AppendFloats(r.gcrf_context, &out);
  out.append(R"(,"mu":)");
  AppendFloats(r.mu, &out);
  out.append(R"(,"latent":)");
  AppendFloats(r.latent, &out);
  absl::StrAppend(&out, R"(,"intervened":)", Bool(r.intervened),
                  R"(,"router_decision":)", Bool(r.router_decision),
                  R"(,"router_probability":)");
  AppendFloat(r.router_probability, &out);
  out.append(R"(,"q_mu":)");
  AppendFloat(r.q_mu, &out);
  out.append(R"(,"q_zero":)");
  AppendFloat(r.q_zero, &out);
  absl::StrAppend(&out, R"(,"mu_selected":)", Bool(r.mu_selected),
                  R"(,"time_unix_us":)", time_unix_us, "}");
  return out;
}

std::string RolloutOutcomeRecord(absl::string_view tenant,
                                 absl::string_view episode_id, bool success,
                                 int64_t time_unix_us) {
  std::string out = R"({"kind":"outcome","tenant":)";
  AppendJsonString(tenant, &out);
  out.append(R"(,"episode_id":)");
  AppendJsonString(episode_id, &out);
  absl::StrAppend(&out, R"(,"success":)", Bool(success), R"(,"time_unix_us":)",
                  time_unix_us, "}");
  return out;
}

const char* RolloutLog::DropName(Drop drop) {
  switch (drop) {
    case Drop::kQueueFull:
      return "queue_full";
    case Drop::kWriteFailed:
      return "write_failed";
    case Drop::kOverBound:
      return "over_bound";
  }
  return "queue_full";
}

absl::Status RolloutLog::Options::Validate() const {
  if (!(latent_sigma >= 0) || !std::isfinite(latent_sigma)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--rollout_sigma must be finite and >= 0, got ", latent_sigma));
  }
  if (latent_sigma > 0 && directory.empty()) {
    return absl::InvalidArgumentError(
        "--rollout_sigma > 0 samples latents for Stage-4 collection and "
        "needs --rollout_log_dir to record them");
  }
  if (records_per_shard < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "records_per_shard must be >= 1, got ", records_per_shard));
  }
  if (shard_max_bytes < kMinShardBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat("--rollout_log_shard_bytes must be >= ", kMinShardBytes,
                     ", got ", shard_max_bytes));
  }
  if (directory_max_bytes < shard_max_bytes) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--rollout_log_max_bytes must be >= --rollout_log_shard_bytes (",
        shard_max_bytes, "), got ", directory_max_bytes));
  }
  if (max_queued_records < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("--rollout_log_max_queued_records must be >= 1, got ",
                     max_queued_records));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<RolloutLog>> RolloutLog::Open(
    const Options& options, const Counters& counters) {
  if (absl::Status valid = options.Validate(); !valid.ok()) return valid;
  if (options.directory.empty()) {
    return absl::InvalidArgumentError("--rollout_log_dir must not be empty");
  }
  if (mkdir(options.directory.c_str(), 0750) != 0 && errno != EEXIST) {
    return absl::FailedPreconditionError(
        absl::StrCat("--rollout_log_dir ", options.directory,
                     ": cannot create (", std::strerror(errno), ")"));
  }
  std::unique_ptr<RolloutLog> log(new RolloutLog(options, counters));
  {
    absl::MutexLock lock(&log->io_mu_);
    // What earlier runs left counts against the bound from the start.
    log->TrimDirectory(options.shard_max_bytes);
    if (absl::Status opened = log->OpenNextShard(); !opened.ok()) {
      return opened;
    }
  }
  log->writer_ = std::thread([raw = log.get()] { raw->WriterLoop(); });
  return log;
}

RolloutLog::RolloutLog(const Options& options, const Counters& counters)
    : options_(options),
      counters_(counters),
      name_prefix_(absl::StrCat(
          options.directory, "/rollouts-",
          absl::FormatTime("%Y%m%dT%H%M%SZ", absl::Now(), absl::UTCTimeZone()),
          "-", getpid(), "-")) {}

RolloutLog::~RolloutLog() {
  {
    absl::MutexLock lock(&queue_mu_);
    stopping_ = true;
  }
  if (writer_.joinable()) writer_.join();
  absl::MutexLock lock(&io_mu_);
  CloseShard();
}

std::string RolloutLog::current_shard() const {
  absl::MutexLock lock(&io_mu_);
  return shard_path_;
}

RolloutLog::Stats RolloutLog::stats() const {
  Stats s;
  s.step_records = step_records_.load();
  s.outcome_records = outcome_records_.load();
  s.write_errors = write_errors_.load();
  for (int i = 0; i < kNumDrops; ++i) s.dropped_records[i] = dropped_[i].load();
  s.shards_removed = shards_removed_.load();
  return s;
}

void RolloutLog::CountDrop(Drop drop, int64_t records) {
  dropped_[static_cast<int>(drop)] += records;
  if (metrics::Counter* c = counters_.dropped_records[static_cast<int>(drop)]) {
    c->Increment(static_cast<double>(records));
  }
}

absl::Status RolloutLog::Enqueue(Chunk chunk) {
  const int64_t records = chunk.records;
  {
    absl::MutexLock lock(&queue_mu_);
    if (queued_records_ + records <= options_.max_queued_records) {
      queued_records_ += records;
      queue_.push_back(std::move(chunk));
      ++enqueued_;
      return absl::OkStatus();
    }
  }
  CountDrop(Drop::kQueueFull, records);
  return absl::ResourceExhaustedError(absl::StrCat(
      "rollout log: the writer is ", options_.max_queued_records,
      " records behind (--rollout_log_max_queued_records); ", records,
      " dropped, counted in gcvla_rollout_records_dropped_total"));
}

void RolloutLog::WriterLoop() {
  for (;;) {
    std::deque<Chunk> chunks;
    {
      absl::MutexLock lock(&queue_mu_);
      auto has_work = [this]() ABSL_SHARED_LOCKS_REQUIRED(queue_mu_) {
        return !queue_.empty() || stopping_;
      };
      queue_mu_.Await(absl::Condition(&has_work));
      if (queue_.empty()) return;  // stopping, nothing left
      chunks.swap(queue_);
      queued_records_ = 0;
    }
    {
      absl::MutexLock lock(&io_mu_);
      for (const Chunk& chunk : chunks) WriteChunk(chunk);
    }
    absl::MutexLock lock(&queue_mu_);
    done_ += static_cast<int64_t>(chunks.size());
  }
}

void RolloutLog::Flush() {
  absl::MutexLock lock(&queue_mu_);
  const int64_t target = enqueued_;
  auto written = [this, target]() ABSL_SHARED_LOCKS_REQUIRED(queue_mu_) {
    return done_ >= target;
  };
  queue_mu_.Await(absl::Condition(&written));
}

bool RolloutLog::ShardHasRoom(const Chunk& chunk) {
  if (fd_ < 0) return false;
  const int64_t bytes = static_cast<int64_t>(chunk.lines.size());
  if (shard_records_ > 0 &&
      (shard_records_ + chunk.records > options_.records_per_shard ||
       shard_bytes_ + bytes > options_.shard_max_bytes)) {
    return false;
  }
  // Another writer's trimming may have removed it: begin a new one rather
  // than write into a file nobody can read.
  struct stat st;
  return fstat(fd_, &st) == 0 && st.st_nlink > 0;
}

void RolloutLog::WriteChunk(const Chunk& chunk) {
  const int64_t bytes = static_cast<int64_t>(chunk.lines.size());
  if (bytes > options_.directory_max_bytes) {
    CountDrop(Drop::kOverBound, chunk.records);
    return;
  }
  if (!ShardHasRoom(chunk)) CloseShard();
  // A chunk longer than a shard gets an empty one of its own: room for it.
  if (fd_ >= 0 && bytes > options_.shard_max_bytes && !TrimDirectory(bytes)) {
    CountDrop(Drop::kOverBound, chunk.records);
    return;
  }
  if (fd_ < 0) {
    if (!TrimDirectory(std::max(bytes, options_.shard_max_bytes)) &&
        !TrimDirectory(bytes)) {
      CountDrop(Drop::kOverBound, chunk.records);
      return;
    }
    if (absl::Status opened = OpenNextShard(); !opened.ok()) {
      ReportWriteError(opened);
      CountDrop(Drop::kWriteFailed, chunk.records);
      return;
    }
  }
  size_t written = 0;
  int error = 0;
  while (written < chunk.lines.size()) {
    const ssize_t n = options_.write_fn
                          ? options_.write_fn(fd_, chunk.lines.data() + written,
                                              chunk.lines.size() - written)
                          : ::write(fd_, chunk.lines.data() + written,
                                    chunk.lines.size() - written);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      error = n < 0 ? errno : ENOSPC;
      break;
    }
    written += static_cast<size_t>(n);
  }
  if (written < chunk.lines.size()) {
    // Cut what part of the chunk went in, so the shard holds whole lines
    // only; if that fails too, end the shard (its cut last line is what
    // the reader skips).
    const absl::Status failed = absl::DataLossError(
        absl::StrCat("rollout log ", shard_path_, ": write failed (",
                     std::strerror(error), ")"));
    if (written > 0 && ftruncate(fd_, shard_bytes_) != 0) CloseShard();
    ReportWriteError(failed);
    CountDrop(Drop::kWriteFailed, chunk.records);
    return;
  }
  shard_bytes_ += bytes;
  shard_records_ += chunk.records;
  failing_ = false;
  std::atomic<int64_t>& total =
      chunk.outcome ? outcome_records_ : step_records_;
  total += chunk.records;
  if (metrics::Counter* c =
          chunk.outcome ? counters_.outcome_records : counters_.step_records) {
    c->Increment(static_cast<double>(chunk.records));
  }
}

void RolloutLog::ReportWriteError(const absl::Status& error) {
  ++write_errors_;
  if (counters_.write_errors != nullptr) counters_.write_errors->Increment();
  if (failing_) return;
  failing_ = true;
  std::fprintf(stderr,
               "gcvla_server: %s; its records are dropped (counted in "
               "gcvla_rollout_records_dropped_total{reason=\"write_failed\"}; "
               "said once until a write succeeds)\n",
               std::string(error.message()).c_str());
}

bool RolloutLog::TrimDirectory(int64_t incoming) {
  std::vector<ShardFile> shards = ListShards(options_.directory);
  int64_t total = 0;
  for (const ShardFile& shard : shards) total += shard.bytes;
  const std::string current = fd_ >= 0 ? shard_path_ : std::string();
  for (const ShardFile& shard : shards) {  // oldest first
    if (total + incoming <= options_.directory_max_bytes) break;
    if (shard.path == current) continue;
    if (unlink(shard.path.c_str()) != 0 && errno != ENOENT) continue;
    total -= shard.bytes;
    ++shards_removed_;
    if (counters_.shards_removed != nullptr) {
      counters_.shards_removed->Increment();
    }
  }
  return total + incoming <= options_.directory_max_bytes;
}

absl::Status RolloutLog::OpenNextShard() {
  // O_EXCL: never append to another writer's shard. Another log of this
  // process, or a replica with the same pid (pid 1 in every container) that
  // started the same second in a shared directory, may hold the name: take
  // the next sequence number.
  std::string path;
  int fd = -1;
  do {
    path = absl::StrFormat("%s%06d.jsonl", name_prefix_, next_shard_++);
    // 0640: the log holds what the robots saw; not for every user.
    fd = open(path.c_str(), O_WRONLY | O_APPEND | O_CREAT | O_EXCL | O_CLOEXEC,
              0640);
  } while (fd < 0 && errno == EEXIST && next_shard_ < 1000000);
  if (fd < 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("--rollout_log_dir: cannot write ", path, " (",
                     std::strerror(errno), ")"));
  }
  fd_ = fd;
  shard_path_ = path;
  shard_records_ = 0;
  shard_bytes_ = 0;
  return absl::OkStatus();
}

void RolloutLog::CloseShard() {
  if (fd_ >= 0) close(fd_);
  fd_ = -1;
  shard_path_.clear();
}

absl::Status RolloutLog::AppendSteps(absl::Span<const RolloutStep> steps) {
  if (steps.empty()) return absl::OkStatus();
  const int64_t now = absl::ToUnixMicros(absl::Now());
  Chunk chunk;
  for (const RolloutStep& step : steps) {
    chunk.lines += RolloutStepRecord(step, options_.fingerprint, now);
    chunk.lines.push_back('\n');
  }
  chunk.records = static_cast<int64_t>(steps.size());
  return Enqueue(std::move(chunk));
}

absl::Status RolloutLog::AppendOutcome(absl::string_view tenant,
                                       absl::string_view episode_id,
                                       bool success) {
  Chunk chunk;
  chunk.lines = RolloutOutcomeRecord(tenant, episode_id, success,
                                     absl::ToUnixMicros(absl::Now()));
  chunk.lines.push_back('\n');
  chunk.records = 1;
  chunk.outcome = true;
  return Enqueue(std::move(chunk));
}

}  // namespace gcvla

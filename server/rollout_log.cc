#include "server/rollout_log.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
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

}  // namespace

std::string RolloutStepRecord(const RolloutStep& step,
                              absl::string_view fingerprint,
                              int64_t time_unix_us) {
  const ActResult& r = *step.result;
  std::string out = R"({"kind":"step","episode_id":)";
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

std::string RolloutOutcomeRecord(absl::string_view episode_id, bool success,
                                 int64_t time_unix_us) {
  std::string out = R"({"kind":"outcome","episode_id":)";
  AppendJsonString(episode_id, &out);
  absl::StrAppend(&out, R"(,"success":)", Bool(success), R"(,"time_unix_us":)",
                  time_unix_us, "}");
  return out;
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
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<RolloutLog>> RolloutLog::Open(
    const Options& options) {
  if (absl::Status valid = options.Validate(); !valid.ok()) return valid;
  if (options.directory.empty()) {
    return absl::InvalidArgumentError("--rollout_log_dir must not be empty");
  }
  if (mkdir(options.directory.c_str(), 0750) != 0 && errno != EEXIST) {
    return absl::FailedPreconditionError(
        absl::StrCat("--rollout_log_dir ", options.directory,
                     ": cannot create (", std::strerror(errno), ")"));
  }
  std::unique_ptr<RolloutLog> log(new RolloutLog(options));
  absl::MutexLock lock(&log->mu_);
  if (absl::Status opened = log->OpenNextShard(); !opened.ok()) return opened;
  return log;
}

RolloutLog::RolloutLog(const Options& options)
    : options_(options),
      name_prefix_(absl::StrCat(
          options.directory, "/rollouts-",
          absl::FormatTime("%Y%m%dT%H%M%SZ", absl::Now(), absl::UTCTimeZone()),
          "-", getpid(), "-")) {}

RolloutLog::~RolloutLog() {
  absl::MutexLock lock(&mu_);
  CloseShard();
}

std::string RolloutLog::current_shard() const {
  absl::MutexLock lock(&mu_);
  return shard_path_;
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
    fd = open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0640);
  } while (fd < 0 && errno == EEXIST && next_shard_ < 1000000);
  std::FILE* file = fd >= 0 ? fdopen(fd, "w") : nullptr;
  if (file == nullptr) {
    const int error = errno;
    if (fd >= 0) close(fd);
    return absl::FailedPreconditionError(
        absl::StrCat("--rollout_log_dir: cannot write ", path, " (",
                     std::strerror(error), ")"));
  }
  shard_ = file;
  shard_path_ = path;
  shard_records_ = 0;
  return absl::OkStatus();
}

void RolloutLog::CloseShard() {
  if (shard_ != nullptr) std::fclose(shard_);
  shard_ = nullptr;
  shard_path_.clear();
}

absl::Status RolloutLog::Write(const std::string& lines, int64_t records) {
  absl::MutexLock lock(&mu_);
  if (shard_ != nullptr && shard_records_ > 0 &&
      shard_records_ + records > options_.records_per_shard) {
    CloseShard();
  }
  if (shard_ == nullptr) {
    if (absl::Status opened = OpenNextShard(); !opened.ok()) return opened;
  }
  if (std::fwrite(lines.data(), 1, lines.size(), shard_) != lines.size() ||
      std::fflush(shard_) != 0) {
    const int error = errno;
    const std::string path = shard_path_;
    CloseShard();
    return absl::DataLossError(absl::StrCat(
        "rollout log ", path, ": write failed (", std::strerror(error), ")"));
  }
  shard_records_ += records;
  return absl::OkStatus();
}

absl::Status RolloutLog::AppendSteps(absl::Span<const RolloutStep> steps) {
  if (steps.empty()) return absl::OkStatus();
  const int64_t now = absl::ToUnixMicros(absl::Now());
  std::string lines;
  for (const RolloutStep& step : steps) {
    lines += RolloutStepRecord(step, options_.fingerprint, now);
    lines.push_back('\n');
  }
  return Write(lines, static_cast<int64_t>(steps.size()));
}

absl::Status RolloutLog::AppendOutcome(absl::string_view episode_id,
                                       bool success) {
  std::string line = RolloutOutcomeRecord(episode_id, success,
                                          absl::ToUnixMicros(absl::Now()));
  line.push_back('\n');
  return Write(line, 1);
}

}  // namespace gcvla

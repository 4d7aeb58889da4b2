#include "client/loadgen/load_generator.h"

#include <algorithm>
#include <atomic>
#include <deque>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "client/loadgen/open_loop_schedule.h"
#include "proto/enum_names.h"

namespace gcvla::loadgen {

// Shared by the threads of one Run(). The times are fixed before any thread
// starts; everything that changes is atomic or guarded by mu.
struct LoadGenerator::RunState {
  absl::Time start;
  absl::Time measure_start;  // start + warm-up
  absl::Time measure_end;    // InfiniteFuture() without a duration
  int64_t max_requests = 0;  // 0: unbounded
  std::atomic<bool> stop{false};
  std::atomic<int64_t> claimed{0};       // measured requests handed out
  std::atomic<int64_t> last_done_us{0};  // last measured completion - start
  int64_t progress_last_ok = 0;          // only the progress thread touches it
  StatsRecorder stats;

  // Open loop: due times waiting for a free sender.
  absl::Mutex mu;
  std::deque<absl::Time> due ABSL_GUARDED_BY(mu);
  bool closed ABSL_GUARDED_BY(mu) = false;

  // Whether a request sent at `now` is measured; claims one of the
  // max_requests when it is, and raises `stop` once they are all claimed
  // or the window has passed.
  bool ClaimMeasured(absl::Time now) {
    if (now < measure_start) return false;
    if (now >= measure_end) {
      stop = true;
      return false;
    }
    if (max_requests > 0 && claimed.fetch_add(1) >= max_requests) {
      stop = true;
      return false;
    }
    return true;
  }

  void NoteDone(absl::Time done) {
    const int64_t us = absl::ToInt64Microseconds(done - start);
    int64_t prev = last_done_us.load();
    while (prev < us && !last_done_us.compare_exchange_weak(prev, us)) {
    }
  }
};

namespace {

absl::Status ValidateLoad(const LoadGenerator::Load& load) {
  if (load.concurrency < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("concurrency must be >= 1, got ", load.concurrency));
  }
  if (load.rate_rps < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("rate_rps must be >= 0, got ", load.rate_rps));
  }
  if (load.duration_s < 0 || load.warmup_s < 0 || load.max_requests < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "duration_s, warmup_s and max_requests must be >= 0, got ",
        load.duration_s, ", ", load.warmup_s, ", ", load.max_requests));
  }
  if (load.duration_s == 0 && load.max_requests == 0) {
    return absl::InvalidArgumentError(
        "a run needs duration_s > 0 or max_requests > 0 to stop");
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::unique_ptr<LoadGenerator>> LoadGenerator::Create(
    const Options& options) {
  if (options.episode_steps < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "episode_steps must be >= 1, got ", options.episode_steps));
  }
  absl::StatusOr<std::unique_ptr<client::PolicyClient>> client =
      client::PolicyClient::Create(options.client);
  if (!client.ok()) return client.status();
  if (absl::Status s = (*client)->WaitForServing(
          absl::Seconds(std::max(0.0, options.wait_for_server_s)));
      !s.ok()) {
    return s;
  }
  absl::StatusOr<v1::ModelInfo> info = (*client)->GetModelInfo();
  if (!info.ok()) return info.status();
  SyntheticFrames::Options frame_options = options.frames;
  frame_options.state_dim = static_cast<int>(info->state_dim());
  absl::StatusOr<std::unique_ptr<SyntheticFrames>> frames =
      SyntheticFrames::Create(frame_options);
  if (!frames.ok()) return frames.status();
  return std::unique_ptr<LoadGenerator>(new LoadGenerator(
      options, *std::move(client), *std::move(info), *std::move(frames)));
}

LoadGenerator::LoadGenerator(const Options& options,
                             std::unique_ptr<client::PolicyClient> client,
                             v1::ModelInfo model_info,
                             std::unique_ptr<SyntheticFrames> frames)
    : options_(options),
      client_(std::move(client)),
      model_info_(std::move(model_info)),
      frames_(std::move(frames)) {}

absl::StatusOr<RunResult> LoadGenerator::Run(const Load& load) {
  if (absl::Status s = ValidateLoad(load); !s.ok()) return s;
  RunState run;
  const int64_t retries_before = client_->retries();
  run.start = absl::Now();
  run.measure_start = run.start + absl::Seconds(load.warmup_s);
  run.measure_end = load.duration_s > 0
                        ? run.measure_start + absl::Seconds(load.duration_s)
                        : absl::InfiniteFuture();
  run.max_requests = load.max_requests;

  absl::Notification finished;
  std::thread progress([&] {
    while (!finished.WaitForNotificationWithTimeout(absl::Seconds(1))) {
      ReportProgress(load, &run);
    }
  });
  if (load.rate_rps > 0) {
    RunOpenLoop(load, &run);
  } else {
    RunClosedLoop(load, &run);
  }
  finished.Notify();
  progress.join();

  RunResult result;
  result.mode = load.rate_rps > 0 ? "open_loop" : "closed_loop";
  result.transport = load.stream ? "stream" : "act";
  result.concurrency = load.concurrency;
  const v1::Priority priority = options_.client.priority;
  result.priority = WireName(
      priority == v1::PRIORITY_UNSPECIFIED ? v1::PRIORITY_NORMAL : priority);
  const v1::ModelSpec& model = options_.client.model;
  result.model = model.version() > 0
                     ? absl::StrCat(model.name(), ":", model.version())
                     : model.name();
  result.target_rate_rps = load.rate_rps;
  result.image_size = options_.frames.image_size;
  result.encoding = WireName(options_.frames.encoding);
  result.warmup_s = load.warmup_s;
  result.measured_s =
      std::max<double>(0, (run.last_done_us.load() * 1e-6) - load.warmup_s);
  result.has_schedule = load.rate_rps > 0;
  const v1::ActOptions asked = EpisodeOptions();
  const v1::RtcOptions& rtc = asked.rtc();
  result.rtc_mode = WireName(
      rtc.mode() == v1::RTC_MODE_UNSPECIFIED ? v1::RTC_MODE_OFF : rtc.mode());
  result.rtc_executed_steps = rtc.executed_steps();
  result.rtc_delay_steps = rtc.delay_steps();
  result.rtc_max_guidance_weight = rtc.max_guidance_weight();
  run.stats.Finalize(&result);
  result.retries = client_->retries() - retries_before;
  return result;
}

bool LoadGenerator::StepAndRecord(client::Episode* episode,
                                  int64_t frame_episode, const absl::Time* due,
                                  RunState* run) {
  if (episode->step() >= options_.episode_steps) episode->Reset();
  const v1::Observation& frame = frames_->Frame(frame_episode, episode->step());
  const absl::Time sent = absl::Now();
  const bool measured = run->ClaimMeasured(sent);
  if (!measured && sent >= run->measure_start) return false;  // stopping
  if (measured && due != nullptr) {
    run->stats.RecordScheduleLag(absl::ToInt64Microseconds(sent - *due));
  }
  absl::StatusOr<v1::ActResponse> response = episode->Step(frame);
  const absl::Time done = absl::Now();
  if (!measured) return true;
  run->NoteDone(done);
  if (response.ok()) {
    run->stats.RecordOk(absl::ToInt64Microseconds(done - sent), *response);
  } else {
    run->stats.RecordError(response.status(),
                           absl::ToInt64Microseconds(done - sent));
  }
  return true;
}

v1::ActOptions LoadGenerator::EpisodeOptions() const {
  v1::ActOptions options;
  options.set_diagnostics(options_.diagnostics);
  const v1::RtcMode mode = options_.rtc.mode();
  if (mode != v1::RTC_MODE_UNSPECIFIED && mode != v1::RTC_MODE_OFF) {
    *options.mutable_rtc() = options_.rtc;
  }
  return options;
}

void LoadGenerator::RunClosedLoop(const Load& load, RunState* run) {
  std::vector<std::thread> episodes;
  for (int i = 0; i < load.concurrency; ++i) {
    episodes.emplace_back(
        [this, i, &load, run] { ClosedLoopEpisode(i, load, run); });
  }
  for (std::thread& t : episodes) t.join();
}

void LoadGenerator::ClosedLoopEpisode(int index, const Load& load,
                                      RunState* run) {
  client::Episode episode(client_.get(), absl::StrCat("loadgen-", index),
                          load.stream ? client::Episode::Transport::kStream
                                      : client::Episode::Transport::kUnary,
                          EpisodeOptions());
  while (!run->stop.load()) StepAndRecord(&episode, index, nullptr, run);
  episode.Finish().IgnoreError();
}

void LoadGenerator::RunOpenLoop(const Load& load, RunState* run) {
  const OpenLoopSchedule schedule =
      OpenLoopSchedule::Create(load.rate_rps).value();  // rate_rps > 0 checked
  std::vector<std::thread> senders;
  for (int i = 0; i < load.concurrency; ++i) {
    senders.emplace_back(
        [this, i, &load, run] { OpenLoopSender(i, load, run); });
  }
  int64_t measured_due = 0;
  for (int64_t i = 0; !run->stop.load(); ++i) {
    const absl::Time due =
        run->start + absl::Microseconds(schedule.SendOffsetUs(i));
    if (due >= run->measure_end) break;
    if (due >= run->measure_start && load.max_requests > 0 &&
        measured_due++ >= load.max_requests) {
      break;
    }
    absl::SleepFor(due - absl::Now());
    absl::MutexLock lock(&run->mu);
    run->due.push_back(due);
  }
  {
    // The senders drain what is due; past measure_end the rest is unsent.
    absl::MutexLock lock(&run->mu);
    run->closed = true;
  }
  for (std::thread& t : senders) t.join();
  absl::MutexLock lock(&run->mu);
  run->stats.RecordUnsent(static_cast<int64_t>(run->due.size()));
}

void LoadGenerator::OpenLoopSender(int index, const Load& load, RunState* run) {
  client::Episode episode(client_.get(), absl::StrCat("loadgen-open-", index),
                          load.stream ? client::Episode::Transport::kStream
                                      : client::Episode::Transport::kUnary,
                          EpisodeOptions());
  while (true) {
    absl::Time due;
    {
      absl::MutexLock lock(&run->mu);
      // The condition runs with run->mu held.
      run->mu.Await(absl::Condition(
          +[](RunState* r) ABSL_EXCLUSIVE_LOCKS_REQUIRED(r->mu) {
            return r->closed || !r->due.empty();
          },
          run));
      // After the stop, what is still queued stays unsent.
      if (run->due.empty() || run->stop.load()) break;
      due = run->due.front();
      run->due.pop_front();
    }
    if (!StepAndRecord(&episode, index, &due, run)) run->stats.RecordUnsent(1);
  }
  episode.Finish().IgnoreError();
}

void LoadGenerator::ReportProgress(const Load& load, RunState* run) {
  if (options_.progress_stream == nullptr) return;
  const StatsRecorder::Progress p = run->stats.TakeProgress();
  const double elapsed_s = absl::ToDoubleSeconds(absl::Now() - run->start);
  const bool warming = absl::Now() < run->measure_start;
  const int64_t last_second = p.ok - run->progress_last_ok;
  run->progress_last_ok = p.ok;
  absl::FPrintF(options_.progress_stream,
                "loadgen: %5.1fs%s C=%d ok %d err %d | last 1 s: %d ok, p50 "
                "%.2f ms p99 %.2f ms, mean batch %.1f\n",
                elapsed_s, warming ? " (warm-up)" : "", load.concurrency, p.ok,
                p.failed, last_second, p.p50_us / 1000.0, p.p99_us / 1000.0,
                p.mean_batch_size);
  std::fflush(options_.progress_stream);
}

}  // namespace gcvla::loadgen

// A perf_analyzer-style load generator for gcvla.v1.PolicyService. Owns one
// PolicyClient (one channel shared by all load threads) and the synthetic
// frame pool, both made once in Create(). Run() drives one load level from
// the calling thread, spawning its own load and progress threads and
// joining them before it returns; one Run() at a time. Every run stops by
// itself: at the duration, at the request count, or both.
#ifndef GCVLA_CLIENT_LOADGEN_LOAD_GENERATOR_H_
#define GCVLA_CLIENT_LOADGEN_LOAD_GENERATOR_H_

#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "client/episode.h"
#include "client/loadgen/run_result.h"
#include "client/loadgen/stats_recorder.h"
#include "client/loadgen/synthetic_frames.h"
#include "client/policy_client.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::loadgen {

class LoadGenerator {
 public:
  struct Options {
    // address (one server, a proxy, or replicas), per-call timeout_ms,
    // retries (gcvla_loadgen turns them off unless --max_attempts > 1, so
    // refusals are measured, not hidden), TLS files and bearer token
    client::PolicyClient::Options client;
    // How long Create() waits for the server to report SERVING; >= 0.
    double wait_for_server_s = 30;
    // Frame pool; its state_dim is replaced by the server's
    // ModelInfo.state_dim so every request is valid.
    SyntheticFrames::Options frames;
    v1::DiagnosticsLevel diagnostics = v1::DIAGNOSTICS_LEVEL_SUMMARY;
    // Real-time chunking asked of every request (client/rtc_flags.h makes
    // it from the flags); mode off or unspecified: not sent. Episodes carry
    // their state, so every step after an episode's first is guided.
    v1::RtcOptions rtc;
    // Steps before an episode starts over (step 0, empty state); >= 1.
    int64_t episode_steps = 200;
    // Where the one-line progress report goes every second; null: quiet.
    std::FILE* progress_stream = nullptr;
  };

  // One load level.
  struct Load {
    // Closed loop: simulated episodes, each sending its next observation
    // when its previous chunk arrives. Open loop: the most requests in
    // flight (sender threads); a due request waits for a free one and that
    // wait is reported as schedule lag. >= 1.
    int concurrency = 1;
    // > 0: open loop at this many requests per second; 0: closed loop.
    double rate_rps = 0;
    bool stream = false;  // StreamActions (one stream per episode) vs Act
    // Measured time after the warm-up; 0 = unbounded (needs max_requests).
    double duration_s = 5;
    // Measured requests to send; 0 = unbounded (needs duration_s).
    int64_t max_requests = 0;
    double warmup_s = 1;  // requests sent before this are not counted
  };

  // Connects, waits for SERVING, reads ModelInfo and encodes the frames.
  static absl::StatusOr<std::unique_ptr<LoadGenerator>> Create(
      const Options& options);

  // Runs `load` to completion. INVALID_ARGUMENT for a bad load (quoted);
  // request failures are counted in the result, not returned.
  absl::StatusOr<RunResult> Run(const Load& load);

  const v1::ModelInfo& model_info() const { return model_info_; }
  const SyntheticFrames& frames() const { return *frames_; }

 private:
  struct RunState;

  LoadGenerator(const Options& options,
                std::unique_ptr<client::PolicyClient> client,
                v1::ModelInfo model_info,
                std::unique_ptr<SyntheticFrames> frames);

  // What every episode sends: diagnostics and RTC as options_ say.
  v1::ActOptions EpisodeOptions() const;
  void RunClosedLoop(const Load& load, RunState* run);
  void ClosedLoopEpisode(int index, const Load& load, RunState* run);
  void RunOpenLoop(const Load& load, RunState* run);
  void OpenLoopSender(int index, const Load& load, RunState* run);
  // Sends one step of `episode` and records it when sent in the window;
  // `due` (open loop, else null) is when the schedule wanted it sent.
  // False when it was not sent because the run is stopping.
  bool StepAndRecord(client::Episode* episode, int64_t frame_episode,
                     const absl::Time* due, RunState* run);
  void ReportProgress(const Load& load, RunState* run);

  const Options options_;
  const std::unique_ptr<client::PolicyClient> client_;
  const v1::ModelInfo model_info_;
  const std::unique_ptr<SyntheticFrames> frames_;
};

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_LOAD_GENERATOR_H_

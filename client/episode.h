#ifndef GCVLA_CLIENT_EPISODE_H_
#define GCVLA_CLIENT_EPISODE_H_

#include <cstdint>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/act_stream.h"
#include "client/policy_client.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// One robot episode against a PolicyClient: stamps each observation with the
// episode id, sends back the previous response's EpisodeState, and counts the
// steps answered. Owns its stream (kStream), opened at the first Step().
// Not thread-safe: one episode, one thread. Invariant: a failed Step()
// changes nothing, so it can be retried with the same or a new observation.
class Episode {
 public:
  enum class Transport { kUnary, kStream };

  // `client` must outlive the episode.
  Episode(PolicyClient* client, std::string episode_id, Transport transport,
          v1::ActOptions default_options = v1::ActOptions());
  ~Episode();

  Episode(const Episode&) = delete;
  Episode& operator=(const Episode&) = delete;

  // One replan. `options_override`, when given, replaces the default options
  // for this step only. Over kStream, a failed step ends the stream (the
  // protocol's rule); a retryable failure is tried again on a new stream
  // under the client's RetryPolicy (for at most its timeout_ms), and after
  // any failure the next Step() opens a new one and carries on from the
  // last good state, which the stateless server accepts.
  absl::StatusOr<v1::ActResponse> Step(
      v1::Observation observation,
      const v1::ActOptions* options_override = nullptr);

  // One replan with the default options but these real-time chunking
  // timings, for a loop where they change from step to step: s = actions of
  // the previous chunk executed when `observation` was taken, d = actions
  // that will run while this request is in flight. The mode and beta stay
  // the default options' (set the mode there). The server checks d <= s <=
  // H - d; on the episode's first step it answers unguided, rtc.applied
  // false.
  absl::StatusOr<v1::ActResponse> StepWithRtcTiming(v1::Observation observation,
                                                    uint32_t executed_steps,
                                                    uint32_t delay_steps);

  // Number of steps answered since construction or Reset().
  int64_t step() const { return step_; }

  // Starts the episode over: step 0, empty state, and a fresh stream.
  void Reset();

  // Closes the stream, if open, and returns its final status (OK for a
  // clean episode, and always OK for kUnary). Step() may be called after.
  absl::Status Finish();

  const std::string& episode_id() const { return episode_id_; }

 private:
  absl::StatusOr<v1::ActResponse> Send(const v1::ActRequest& request);

  PolicyClient* const client_;
  const std::string episode_id_;
  const Transport transport_;
  const v1::ActOptions default_options_;
  std::unique_ptr<ActStream> stream_;
  v1::EpisodeState state_;
  int64_t step_ = 0;
};

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_EPISODE_H_

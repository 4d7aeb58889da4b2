#include "client/episode.h"

#include <utility>

#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/retry_policy.h"

namespace gcvla::client {

Episode::Episode(PolicyClient* client, std::string episode_id,
                 Transport transport, v1::ActOptions default_options)
    : client_(client),
      episode_id_(std::move(episode_id)),
      transport_(transport),
      default_options_(std::move(default_options)) {}

Episode::~Episode() { Finish().IgnoreError(); }

absl::StatusOr<v1::ActResponse> Episode::Step(
    v1::Observation observation, const v1::ActOptions* options_override) {
  v1::ActRequest request;
  request.set_episode_id(episode_id_);
  *request.mutable_observation() = std::move(observation);
  *request.mutable_state() = state_;
  if (!client_->options().model.name().empty()) {
    *request.mutable_model() = client_->options().model;
  }
  request.set_priority(client_->options().priority);
  *request.mutable_options() =
      options_override != nullptr ? *options_override : default_options_;
  absl::StatusOr<v1::ActResponse> response = Send(request);
  if (!response.ok()) return response.status();
  state_ = response->next_state();
  ++step_;
  return response;
}

absl::StatusOr<v1::ActResponse> Episode::StepWithRtcTiming(
    v1::Observation observation, uint32_t executed_steps,
    uint32_t delay_steps) {
  v1::ActOptions options = default_options_;
  options.mutable_rtc()->set_executed_steps(executed_steps);
  options.mutable_rtc()->set_delay_steps(delay_steps);
  return Step(std::move(observation), &options);
}

absl::StatusOr<v1::ActResponse> Episode::Send(const v1::ActRequest& request) {
  if (transport_ == Transport::kUnary) return client_->Act(request);
  // A failed step has ended its stream; a retry opens a new one (on a
  // balanced channel, likely to another replica) and sends the same state.
  const absl::Time give_up =
      absl::Now() + absl::Milliseconds(client_->options().timeout_ms);
  int retries = 0;
  absl::StatusOr<v1::ActResponse> response = CallWithRetries<v1::ActResponse>(
      client_->options().retry, give_up,
      [&]() -> absl::StatusOr<v1::ActResponse> {
        if (stream_ == nullptr) stream_ = client_->OpenStream();
        absl::StatusOr<v1::ActResponse> answer = stream_->Act(request);
        if (!answer.ok()) stream_.reset();
        return answer;
      },
      &retries);
  client_->CountRetries(retries);
  return response;
}

void Episode::Reset() {
  // The old stream's status belongs to the episode being abandoned.
  Finish().IgnoreError();
  state_.Clear();
  step_ = 0;
}

absl::Status Episode::Finish() {
  if (stream_ == nullptr) return absl::OkStatus();
  absl::Status status = stream_->Finish();
  stream_.reset();
  return status;
}

}  // namespace gcvla::client

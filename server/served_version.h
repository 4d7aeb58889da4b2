// ServedVersion: one loaded version of one model and the parts that serve
// it: its PolicyModel, its RequestDecoder (whose EpisodeStateCodec binds
// the version's fingerprint), its ModelRunner and its queue in the server's
// one ActScheduler, so that a batch never mixes models or versions.
// ModelTable owns each through a shared_ptr that requests routed to it copy,
// so a version unloaded while a request is queued or running stays alive until
// that request is answered. Destruction stops its queue (queued requests still
// run). Thread-safety: everything but the destructor may be called from any
// thread; the queue and the decoder are thread-safe.
#ifndef GCVLA_SERVER_SERVED_VERSION_H_
#define GCVLA_SERVER_SERVED_VERSION_H_

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "gcvla/v1/policy.pb.h"
#include "models/policy_model.h"
#include "server/act_task.h"
#include "server/model_runner.h"
#include "server/request_decoder.h"

namespace gcvla {

class ServedVersion {
 public:
  struct Options {
    // Its queue's batching (model = the version's model name, set here).
    ActScheduler::QueueOptions queue;
    ActScheduler* scheduler = nullptr;  // not owned, must outlive the version
    // Where `queue` came from, for ListModels: "flags" or a batching.json.
    std::string batching_source = "flags";
    RequestLimits limits;
    EpisodeStateKeys state_keys;
    ModelRunner::Options runner;  // not owned, must outlive the version
  };

  // INVALID_ARGUMENT for bad limits or batching options; UNAVAILABLE when
  // the scheduler is stopping.
  static absl::StatusOr<std::unique_ptr<ServedVersion>> Create(
      std::string name, int64_t version, std::unique_ptr<PolicyModel> model,
      const Options& options);
  ~ServedVersion() = default;

  // Runs the model directly (not through the scheduler) on one synthetic
  // row and on a full batch: the first batches' one-time costs are paid
  // before any request waits for them.
  absl::Status Warmup() const;

  const std::string& name() const { return name_; }
  int64_t version() const { return version_; }
  const PolicyModel& model() const { return *model_; }
  const std::string& fingerprint() const { return model_->fingerprint(); }
  const RequestDecoder& decoder() const { return *decoder_; }
  ActScheduler::Queue& queue() const { return *queue_; }
  // GetModelInfo's answer for this version.
  const v1::ModelInfo& info() const { return info_; }
  // ListModels' account of its queue's batching.
  const v1::BatchingSettings& batching() const { return batching_; }

  // When a request whose episode state verified last decoded here
  // (InfinitePast: never): what keeps a retired version loaded. A request
  // merely routed here by the fingerprint its state names does not count.
  void Touch(absl::Time now) { last_request_us_ = absl::ToUnixMicros(now); }
  absl::Time last_request() const {
    return absl::FromUnixMicros(last_request_us_.load());
  }

 private:
  ServedVersion(std::string name, int64_t version,
                std::unique_ptr<PolicyModel> model, int max_batch_size);

  const std::string name_;
  const int64_t version_;
  const int max_batch_size_;
  std::unique_ptr<PolicyModel> model_;
  std::unique_ptr<RequestDecoder> decoder_;
  std::unique_ptr<ModelRunner> runner_;
  v1::ModelInfo info_;
  v1::BatchingSettings batching_;
  std::atomic<int64_t> last_request_us_{
      absl::ToUnixMicros(absl::InfinitePast())};
  // Last: stopped and destroyed first, while the runner and model live.
  std::unique_ptr<ActScheduler::Queue> queue_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_SERVED_VERSION_H_

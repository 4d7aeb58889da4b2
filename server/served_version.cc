#include "server/served_version.h"

#include <utility>
#include <vector>

#include "models/synthetic_observation.h"
#include "server/model_batching.h"
#include "server/model_info.h"

namespace gcvla {

ServedVersion::ServedVersion(std::string name, int64_t version,
                             std::unique_ptr<PolicyModel> model,
                             int max_batch_size)
    : name_(std::move(name)),
      version_(version),
      max_batch_size_(max_batch_size),
      model_(std::move(model)) {}

absl::StatusOr<std::unique_ptr<ServedVersion>> ServedVersion::Create(
    std::string name, int64_t version, std::unique_ptr<PolicyModel> model,
    const Options& options) {
  std::unique_ptr<ServedVersion> v(
      new ServedVersion(std::move(name), version, std::move(model),
                        options.queue.max_batch_size));
  absl::StatusOr<RequestDecoder> decoder =
      RequestDecoder::Create(v->model_->config(), v->model_->fingerprint(),
                             options.limits, options.state_keys);
  if (!decoder.ok()) return decoder.status();
  v->decoder_ = std::make_unique<RequestDecoder>(*std::move(decoder));
  v->runner_ = std::make_unique<ModelRunner>(v->model_.get(), options.runner);
  v->info_ = MakeModelInfo(v->model_->config(), v->model_->fingerprint(),
                           v->model_->config().ToJson(), options.limits);
  v->info_.set_model_name(v->name_);
  v->info_.set_model_version(v->version_);
  v->info_.set_precision(std::string(PrecisionName(v->model_->precision())));
  ActScheduler::QueueOptions queue = options.queue;
  queue.model = v->name_;
  absl::StatusOr<std::unique_ptr<ActScheduler::Queue>> added =
      options.scheduler->AddQueue(queue, v->runner_.get());
  if (!added.ok()) return added.status();
  v->queue_ = *std::move(added);
  v->batching_ = BatchingSettingsOf(queue, options.batching_source);
  return v;
}

absl::Status ServedVersion::Warmup() const {
  const ModelConfig& config = model_->config();
  std::vector<ActInput> batch;
  for (int i = 0; i < max_batch_size_; ++i) {
    batch.push_back(SyntheticActInput(config, i));
  }
  for (int size : {1, max_batch_size_}) {
    for (const absl::StatusOr<ActResult>& row :
         model_->Act(absl::MakeConstSpan(batch.data(), size))) {
      if (!row.ok()) return row.status();
    }
  }
  return absl::OkStatus();
}

}  // namespace gcvla

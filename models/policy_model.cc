#include "models/policy_model.h"

#include "absl/strings/str_cat.h"
#include "models/gcvla_policy.h"
#include "models/model_weights.h"
#include "models/package/model_package.h"
#include "models/policy_batch.h"

namespace gcvla {

struct PolicyModel::Impl {
  ModelConfig config;
  std::string fingerprint;
  torch::Device device{torch::kCPU};
  GcvlaPolicy policy{nullptr};
};

PolicyModel::PolicyModel() : impl_(std::make_unique<Impl>()) {}
PolicyModel::~PolicyModel() = default;

absl::StatusOr<std::unique_ptr<PolicyModel>> PolicyModel::Load(
    const std::string& package_dir, const Options& options) {
  absl::StatusOr<ModelPackage> package = ReadModelPackage(package_dir);
  if (!package.ok()) return package.status();
  std::unique_ptr<PolicyModel> model(new PolicyModel());
  Impl& impl = *model->impl_;
  try {
    impl.device = torch::Device(options.device);
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("device \"", options.device, "\" is not a torch device"));
  }
  if (options.intra_op_threads > 0)
    at::set_num_threads(options.intra_op_threads);
  impl.config = package->config;
  impl.fingerprint = package->fingerprint;
  impl.policy = GcvlaPolicy(impl.config);
  if (absl::Status s = LoadWeights(package->weights, *impl.policy); !s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(package_dir, "/", kWeightsFile, ": ", s.message()));
  }
  try {
    impl.policy->to(impl.device);
  } catch (const c10::Error& e) {
    return absl::FailedPreconditionError(
        absl::StrCat("cannot place the model on device \"", options.device,
                     "\": ", e.what_without_backtrace()));
  }
  impl.policy->eval();
  return model;
}

absl::StatusOr<std::vector<ActResult>> PolicyModel::Act(
    absl::Span<const ActInput> batch) {
  if (batch.empty()) return std::vector<ActResult>();
  for (size_t r = 0; r < batch.size(); ++r) {
    if (absl::Status s = ValidateActInput(impl_->config, r, batch[r]);
        !s.ok()) {
      return s;
    }
  }
  try {
    c10::InferenceMode inference_mode;
    const PolicyBatch on_device =
        ToDevice(BuildPolicyBatch(impl_->config, batch), impl_->device);
    return SplitPolicyOutput(impl_->policy->Act(on_device), batch);
  } catch (const c10::Error& e) {
    return absl::InternalError(
        absl::StrCat("model computation failed: ", e.what_without_backtrace()));
  }
}

const ModelConfig& PolicyModel::config() const { return impl_->config; }
const std::string& PolicyModel::fingerprint() const {
  return impl_->fingerprint;
}
GcvlaPolicy& PolicyModel::policy() { return impl_->policy; }

}  // namespace gcvla

#include "models/torch_policy_model.h"

#include <malloc.h>

#include <new>

#include "absl/strings/str_cat.h"
#include "models/compute_threads.h"
#include "models/gcvla_policy.h"
#include "models/model_weights.h"
#include "models/nn/attention.h"
#include "models/package/model_package.h"
#include "models/policy_batch.h"

namespace gcvla {

struct TorchPolicyModel::Impl {
  ModelConfig config;
  std::string fingerprint;
  torch::Device device{torch::kCPU};
  Precision precision = Precision::kFp32;
  GcvlaPolicy policy{nullptr};
};

TorchPolicyModel::TorchPolicyModel() : impl_(std::make_unique<Impl>()) {}
TorchPolicyModel::~TorchPolicyModel() = default;

absl::StatusOr<std::unique_ptr<TorchPolicyModel>> TorchPolicyModel::Load(
    const std::string& package_dir, const Options& options) {
  absl::StatusOr<ModelPackage> package =
      ReadModelPackage(package_dir, options.package);
  if (!package.ok()) return package.status();
  // Before the modules of this config are built (allocated).
  if (absl::Status s = CheckWeightsHoldConfig(*package); !s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(package_dir, "/", s.message()));
  }
  std::unique_ptr<TorchPolicyModel> model(new TorchPolicyModel());
  Impl& impl = *model->impl_;
  try {
    impl.device = torch::Device(options.device);
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("device \"", options.device, "\" is not a torch device"));
  }
  SetComputeThreads(options.intra_op_threads);
  impl.config = package->config;
  impl.fingerprint = package->fingerprint;
  impl.policy = GcvlaPolicy(impl.config);
  if (absl::Status s = LoadWeights(package->weights, *impl.policy); !s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(package_dir, "/", kWeightsFile, ": ", s.message()));
  }
  try {
    impl.policy->to(impl.device);
    FuseAttentionProjections(*impl.policy);
    SetMatmulPrecision(options.precision, *impl.policy);
    impl.precision = options.precision;
    // The fp32 copies bf16 replaced were freed in blocks the heap keeps
    // (models/allocator_tuning.h): give their pages back.
    if (options.precision == Precision::kBf16) malloc_trim(0);
  } catch (const c10::Error& e) {
    return absl::FailedPreconditionError(
        absl::StrCat("cannot place the model on device \"", options.device,
                     "\": ", e.what_without_backtrace()));
  }
  if (options.precision == Precision::kBf16) {
    if (absl::Status s = CheckBf16LinearRuns(impl.device); !s.ok()) return s;
  }
  impl.policy->eval();
  return model;
}

std::vector<absl::StatusOr<ActResult>> TorchPolicyModel::Act(
    absl::Span<const ActInput> batch) {
  std::vector<absl::StatusOr<ActResult>> results(
      batch.size(), absl::InternalError("row not computed"));
  // Refused rows fail alone; the rest run as one batch.
  std::vector<ActInput> valid;
  std::vector<size_t> valid_rows;
  for (size_t r = 0; r < batch.size(); ++r) {
    absl::Status s = ValidateActInput(impl_->config, r, batch[r]);
    if (s.ok()) {
      valid_rows.push_back(r);
    } else {
      results[r] = std::move(s);
    }
  }
  if (valid_rows.empty()) return results;
  absl::Span<const ActInput> rows = batch;
  if (valid_rows.size() < batch.size()) {
    for (size_t r : valid_rows) valid.push_back(batch[r]);
    rows = valid;
  }
  absl::Status failure;
  try {
    c10::InferenceMode inference_mode;
    const PolicyBatch on_device =
        ToDevice(BuildPolicyBatch(impl_->config, rows), impl_->device);
    std::vector<ActResult> computed =
        SplitPolicyOutput(impl_->policy->Act(on_device), rows);
    for (size_t i = 0; i < valid_rows.size(); ++i) {
      results[valid_rows[i]] = std::move(computed[i]);
    }
    return results;
  } catch (const c10::Error& e) {
    failure = absl::InternalError(
        absl::StrCat("model computation failed: ", e.what_without_backtrace()));
  } catch (const std::bad_alloc&) {
    failure = absl::InternalError(absl::StrCat(
        "model computation ran out of memory for a batch of ", rows.size()));
  } catch (const std::exception& e) {  // a kernel library's own (oneDNN)
    failure = absl::InternalError(
        absl::StrCat("model computation failed: ", e.what()));
  }
  for (size_t r : valid_rows) results[r] = failure;
  return results;
}

const ModelConfig& TorchPolicyModel::config() const { return impl_->config; }
const std::string& TorchPolicyModel::fingerprint() const {
  return impl_->fingerprint;
}
Precision TorchPolicyModel::precision() const { return impl_->precision; }
GcvlaPolicy& TorchPolicyModel::policy() { return impl_->policy; }

}  // namespace gcvla

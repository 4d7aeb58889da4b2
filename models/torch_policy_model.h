// TorchPolicyModel: the GC-VLA + GCRF policy of a loaded package, computed
// with libtorch. Owns the config, the fingerprint and the modules (behind a
// pimpl, so including this header costs no torch). Act() may be called from
// several worker threads at once; the weights are read-only after Load().
#ifndef GCVLA_MODELS_TORCH_POLICY_MODEL_H_
#define GCVLA_MODELS_TORCH_POLICY_MODEL_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "models/package/model_package.h"
#include "models/policy_model.h"
#include "models/precision.h"

namespace gcvla {

class GcvlaPolicy;  // models/gcvla_policy.h: the torch-level implementation

class TorchPolicyModel final : public PolicyModel {
 public:
  struct Options {
    // "cpu", "cuda", "cuda:1": every tensor is placed on this device.
    std::string device = "cpu";
    // libtorch intra-op threads (0: one per core), set process-wide by
    // Load() through SetComputeThreads (models/compute_threads.h), which
    // also keeps OpenBLAS to one thread.
    int intra_op_threads = 1;
    // Where the package's files must lie and how much they may make the
    // load allocate (models/package/model_package.h), checked before any
    // weight is read or tensor built.
    PackageReadOptions package;
    // What the matmul weights are held and multiplied in
    // (SetMatmulPrecision, models/gcvla_policy.h); the package's tensors,
    // F32, BF16 or F16, are converted to it on load.
    Precision precision = Precision::kFp32;
  };

  // Loads and verifies a package directory (config.json, model.safetensors,
  // manifest.json). The error names the first problem found.
  static absl::StatusOr<std::unique_ptr<TorchPolicyModel>> Load(
      const std::string& package_dir, const Options& options);

  ~TorchPolicyModel() override;

  // Rows that fail ValidateActInput() are refused alone; the valid rows run
  // as one batch. A libtorch error or an allocation failure during that
  // batch fails its rows with INTERNAL.
  std::vector<absl::StatusOr<ActResult>> Act(
      absl::Span<const ActInput> batch) override;

  const ModelConfig& config() const override;
  const std::string& fingerprint() const override;
  Precision precision() const override;

  // The modules themselves, for the model tool and the benchmarks.
  GcvlaPolicy& policy();

 private:
  TorchPolicyModel();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gcvla

#endif  // GCVLA_MODELS_TORCH_POLICY_MODEL_H_

// PolicyModel: the served GC-VLA + GCRF policy behind a torch-free interface.
// Owns the loaded package (config, weights, fingerprint) and the libtorch
// modules (hidden behind a pimpl so including this header costs no torch).
// Act() may be called from several worker threads at once; the weights are
// read-only after Load().
#ifndef GCVLA_MODELS_POLICY_MODEL_H_
#define GCVLA_MODELS_POLICY_MODEL_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "models/act_types.h"
#include "models/model_config.h"

namespace gcvla {

class GcvlaPolicy;  // models/gcvla_policy.h: the torch-level implementation

class PolicyModel {
 public:
  struct Options {
    // "cpu", "cuda", "cuda:1": every tensor is placed on this device.
    std::string device = "cpu";
    // libtorch intra-op threads; 0 leaves libtorch's default.
    int intra_op_threads = 0;
  };

  // Loads and verifies a package directory (config.json, model.safetensors,
  // manifest.json). The error names the first problem found.
  static absl::StatusOr<std::unique_ptr<PolicyModel>> Load(
      const std::string& package_dir, const Options& options);

  ~PolicyModel();

  // One replan for a batch of prepared observations; rows are independent
  // (each has its own seed and options). Returns one result per input, in
  // order. INVALID_ARGUMENT names the row and field of a malformed input.
  absl::StatusOr<std::vector<ActResult>> Act(absl::Span<const ActInput> batch);

  const ModelConfig& config() const;
  // "sha256:<hex>" of manifest.json; bound into every EpisodeState.
  const std::string& fingerprint() const;
  GcvlaPolicy& policy();

 private:
  PolicyModel();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gcvla

#endif  // GCVLA_MODELS_POLICY_MODEL_H_

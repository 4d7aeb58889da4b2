// PolicyModel: what the server needs of a served policy, and nothing of
// torch. The libtorch GC-VLA + GCRF model is TorchPolicyModel
// (models/torch_policy_model.h); tests serve a FakePolicyModel
// (tests/testing/fake_policy_model.h). The server owns one instance and calls
// Act() from its model worker threads, several at once when num_workers > 1:
// implementations must allow concurrent Act() calls. config() and
// fingerprint() never change after construction.
#ifndef GCVLA_MODELS_POLICY_MODEL_H_
#define GCVLA_MODELS_POLICY_MODEL_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "models/act_types.h"
#include "models/model_config.h"
#include "models/precision.h"

namespace gcvla {

class PolicyModel {
 public:
  virtual ~PolicyModel() = default;

  // One replan for each prepared observation; rows are independent (each
  // has its own seed and options). Returns exactly one result per input, in
  // order. A row the model refuses fails alone (INVALID_ARGUMENT naming the
  // row and field) while the others are computed; a failure of the batch's
  // computation fails every row it covered (INTERNAL).
  virtual std::vector<absl::StatusOr<ActResult>> Act(
      absl::Span<const ActInput> batch) = 0;

  virtual const ModelConfig& config() const = 0;
  // "sha256:<hex>" of the package's manifest.json; bound into every
  // EpisodeState.
  virtual const std::string& fingerprint() const = 0;
  // What the matmuls run in (models/precision.h); ModelInfo and
  // gcvla_model_info report it.
  virtual Precision precision() const { return Precision::kFp32; }
};

}  // namespace gcvla

#endif  // GCVLA_MODELS_POLICY_MODEL_H_

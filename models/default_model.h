// The embedded default model: the tiny config compiled into the binary and
// its package generated deterministically (seed 0), so `gcvla_server` with
// no --model_dir serves the same model, with the same fingerprint, on
// every machine. Thread-safety: plain function.
#ifndef GCVLA_MODELS_DEFAULT_MODEL_H_
#define GCVLA_MODELS_DEFAULT_MODEL_H_

#include <memory>

#include "absl/status/statusor.h"
#include "models/torch_policy_model.h"

namespace gcvla {

// Writes the package to a fresh temporary directory, loads it, and removes
// the directory (the loaded model keeps everything in memory).
absl::StatusOr<std::unique_ptr<TorchPolicyModel>> LoadDefaultModel(
    const TorchPolicyModel::Options& options);

}  // namespace gcvla

#endif  // GCVLA_MODELS_DEFAULT_MODEL_H_

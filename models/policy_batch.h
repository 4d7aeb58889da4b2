// Conversions between the torch-free ActInput/ActResult rows and the
// batched tensors GcvlaPolicy computes on. Thread-safety: pure functions.
#ifndef GCVLA_MODELS_POLICY_BATCH_H_
#define GCVLA_MODELS_POLICY_BATCH_H_

#include <vector>

#include "absl/status/status.h"
#include "absl/types/span.h"
#include "models/act_types.h"
#include "models/gcvla_policy.h"

namespace gcvla {

// INVALID_ARGUMENT naming the row and field of a malformed input.
absl::Status ValidateActInput(const ModelConfig& config, size_t row,
                              const ActInput& input);

// Builds the batch on the CPU; each row's x_0 comes from its own seed.
PolicyBatch BuildPolicyBatch(const ModelConfig& config,
                             absl::Span<const ActInput> inputs);

PolicyBatch ToDevice(const PolicyBatch& batch, const torch::Device& device);

std::vector<ActResult> SplitPolicyOutput(const PolicyOutput& output,
                                         absl::Span<const ActInput> inputs);

}  // namespace gcvla

#endif  // GCVLA_MODELS_POLICY_BATCH_H_

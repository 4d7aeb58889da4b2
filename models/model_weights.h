// Moving weights between a GcvlaPolicy and a package's safetensors: the
// expected tensor list (names and shapes straight from the module tree, so
// the package, the C++ modules and a PyTorch export agree by construction),
// loading with validation, and the deterministic initialization that
// `gcvla-model init` writes. Thread-safety: plain functions; a module being
// loaded must not be in use.
#ifndef GCVLA_MODELS_MODEL_WEIGHTS_H_
#define GCVLA_MODELS_MODEL_WEIGHTS_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "models/gcvla_policy.h"
#include "models/init_package.h"
#include "models/package/model_package.h"
#include "models/package/safetensors.h"

namespace gcvla {

// Every parameter of the module tree, sorted by name.
std::vector<ExpectedTensor> ExpectedTensors(GcvlaPolicyImpl& policy);

// Validates `weights` against the module's parameters (first problem wins)
// and copies them in.
absl::Status LoadWeights(const SafetensorsFile& weights,
                         GcvlaPolicyImpl& policy);

// Deterministic initial weights: the same (config, seed) gives the same
// values on every run. Linear/conv weights U(+-1/sqrt(fan_in)), biases 0,
// LayerNorm 1/0, embeddings and learned tokens N(0, 0.02), codebook N(0, 1),
// and the reader's output projections 0 (a fresh reader is a no-op).
void InitializeWeights(uint64_t seed, GcvlaPolicyImpl& policy);

// Every parameter, sorted by name, in the dtype it is held in: BF16 for the
// matmul weights SetMatmulPrecision(kBf16) narrowed, F32 otherwise.
std::vector<TensorToWrite> ExportWeights(GcvlaPolicyImpl& policy);

}  // namespace gcvla

#endif  // GCVLA_MODELS_MODEL_WEIGHTS_H_

// InitPackage: writes a package with deterministic initial weights (same
// config and seed => byte-identical files). Torch-free header, so server/
// can create its embedded default model without including libtorch.
#ifndef GCVLA_MODELS_INIT_PACKAGE_H_
#define GCVLA_MODELS_INIT_PACKAGE_H_

#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "models/model_config.h"

namespace gcvla {

absl::Status InitPackage(const ModelConfig& config, uint64_t seed,
                         const std::string& out_dir);

}  // namespace gcvla

#endif  // GCVLA_MODELS_INIT_PACKAGE_H_

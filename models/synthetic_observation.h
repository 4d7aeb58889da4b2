// Deterministic synthetic observations for demos, tests and benchmarks: a
// smooth background with a bright block whose place depends on `scene`, per
// view, plus a matching instruction and state. Torch-free.
#ifndef GCVLA_MODELS_SYNTHETIC_OBSERVATION_H_
#define GCVLA_MODELS_SYNTHETIC_OBSERVATION_H_

#include <cstdint>
#include <vector>

#include "models/act_types.h"
#include "models/model_config.h"

namespace gcvla {

// width x height RGB8, row-major HWC.
std::vector<uint8_t> SyntheticImage(int width, int height, int scene, int view);

// All three views present, at the model's image size; options left default.
ActInput SyntheticActInput(const ModelConfig& config, int scene);

}  // namespace gcvla

#endif  // GCVLA_MODELS_SYNTHETIC_OBSERVATION_H_

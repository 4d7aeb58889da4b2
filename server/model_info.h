// MakeModelInfo: the GetModelInfo answer, everything a client needs to build
// valid requests (image size, slots, state_dim, limits) and to read the
// action chunk (layout, physical dims), from the served package. Stateless.
#ifndef GCVLA_SERVER_MODEL_INFO_H_
#define GCVLA_SERVER_MODEL_INFO_H_

#include <string>

#include "gcvla/v1/policy.pb.h"
#include "models/model_config.h"
#include "server/request_decoder.h"

namespace gcvla {

// `config_json` is the package's config.json, passed through verbatim.
v1::ModelInfo MakeModelInfo(const ModelConfig& config,
                            const std::string& fingerprint,
                            const std::string& config_json,
                            const RequestLimits& limits);

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_INFO_H_

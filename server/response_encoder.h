// EncodeActResponse: writes one model ActResult into the wire ActResponse at
// the request's diagnostics level. NONE: actions, state and seed only;
// SUMMARY: + GCRF diagnostics and GC slot_valid / confidence / valid_slots;
// FULL: + the 300 GC tokens and a 10x10 magnitude map per present view when
// the package has a codebook. Leaves `timing` to the service. Stateless.
#ifndef GCVLA_SERVER_RESPONSE_ENCODER_H_
#define GCVLA_SERVER_RESPONSE_ENCODER_H_

#include <string>

#include "gcvla/v1/policy.pb.h"
#include "models/act_types.h"
#include "models/model_config.h"
#include "server/episode_state_codec.h"
#include "server/request_decoder.h"

namespace gcvla {

// `out` is overwritten except for its timing. `result` is the row the model
// returned for `request`; GC vectors of any length other than kGcSlots are
// left out rather than read past.
void EncodeActResponse(const ActResult& result, const DecodedRequest& request,
                       const ModelConfig& config,
                       const std::string& fingerprint,
                       const EpisodeStateCodec& codec, v1::ActResponse* out);

}  // namespace gcvla

#endif  // GCVLA_SERVER_RESPONSE_ENCODER_H_

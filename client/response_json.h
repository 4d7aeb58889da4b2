#ifndef GCVLA_CLIENT_RESPONSE_JSON_H_
#define GCVLA_CLIENT_RESPONSE_JSON_H_

// Readable JSON views of responses, for the CLI and for logs. Stateless;
// safe from any thread. Floats are printed with the fewest digits that
// round-trip the float (0.1f prints as 0.1, not 0.10000000149011612).

#include <nlohmann/json.hpp>

#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// Keys: episode_id, step, seed, model_fingerprint, next_state_bytes (size of
// the opaque blob, not the blob); actions (H_A objects {dim_name: value} of
// the physical dims only) and rows (the H_A raw action_dim-wide rows);
// timing {queue_us, preprocess_us, compute_us, total_us, batch_size}; gcrf
// (when present); gc {valid_slots, mean_confidence over valid slots (null
// when none), and tokens / magnitude_maps {slot name: 100 values} when
// present} (when present).
nlohmann::json ActResponseToJson(const v1::ActResponse& response);

// Every ModelInfo field under its proto name; config_json parsed into an
// object when it is valid JSON, else kept as the string.
nlohmann::json ModelInfoToJson(const v1::ModelInfo& info);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_RESPONSE_JSON_H_

#ifndef GCVLA_CLIENT_RESPONSE_JSON_H_
#define GCVLA_CLIENT_RESPONSE_JSON_H_

// Readable JSON views of responses, for the CLI and for logs. Stateless;
// safe from any thread. Each float is stored as the double of its shortest
// decimal form; print with JsonText (json_text.h) to see that form
// (0.005850685f as 0.005850685, not 0.0058506849999999996).

#include <nlohmann/json.hpp>

#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// How the action chunk is laid out; each layout appears alone, never both.
struct ActResponseJsonOptions {
  // false: dim_names and actions (H_A rows of the physical dims, one value
  // per name). true: physical_dims, dim_names and rows (the H_A raw
  // action_dim-wide transport rows, zeros in the non-physical columns).
  bool transport_rows = false;
};

// Keys: episode_id, step, seed, model_fingerprint, next_state_bytes (size of
// the opaque blob, not the blob); the actions as options say (only full rows;
// a physical dim outside the row is left out with its name); timing {queue_us,
// preprocess_us, compute_us, total_us, batch_size}; gcrf (when present); gc
// {valid_slots, mean_confidence over valid slots (null when none), and tokens /
// magnitude_maps {slot name: 100 values} when present} (when present); rtc
// {applied, executed_steps, delay_steps, prefix_max_abs_error,
// overlap_rms_error, guidance_weight_max} (when present).
nlohmann::json ActResponseToJson(const v1::ActResponse& response,
                                 const ActResponseJsonOptions& options = {});

// Every ModelInfo field under its proto name; config_json parsed into an
// object when it is valid JSON, else kept as the string.
nlohmann::json ModelInfoToJson(const v1::ModelInfo& info);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_RESPONSE_JSON_H_

// The server's msgpack messages to an openpi client: the metadata map sent
// on connect and the answer map of one observation (actions as a float32
// [H, n] NumPy array of the chosen transport-row dims, copied from the
// ActResponse's chunk, so they equal the gRPC answer to the float; timing,
// episode, model, GCRF). NumPy arrays are packed as openpi's msgpack_numpy
// packs them, bin keys included (its client looks for b"__ndarray__").
// Stateless.
#ifndef GCVLA_SERVER_OPENPI_OPENPI_ANSWER_H_
#define GCVLA_SERVER_OPENPI_OPENPI_ANSWER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::openpi {

// INTERNAL when a dim lies outside the response's transport row.
absl::StatusOr<std::string> EncodeAnswer(const v1::ActResponse& response,
                                         const std::vector<uint32_t>& dims);

std::string EncodeMetadata(const v1::ModelInfo& info,
                           const std::vector<uint32_t>& dims,
                           const std::string& mapping_name,
                           const std::string& episode_id);

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_OPENPI_ANSWER_H_

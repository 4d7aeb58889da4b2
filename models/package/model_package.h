// A model package on disk: config.json, model.safetensors and a manifest
// recording each file's size and sha256. Reading verifies sizes and
// checksums before parsing; the fingerprint (hash of the manifest) identifies
// the exact weights in every response and EpisodeState.
#ifndef GCVLA_MODELS_PACKAGE_MODEL_PACKAGE_H_
#define GCVLA_MODELS_PACKAGE_MODEL_PACKAGE_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "models/model_config.h"
#include "models/package/manifest.h"
#include "models/package/safetensors.h"

namespace gcvla {

// A tensor the model needs: its module path and shape (dtype is always F32).
struct ExpectedTensor {
  std::string name;
  std::vector<int64_t> shape;
};

// A package read and verified by ReadModelPackage. Plain data: immutable once
// returned, safe to share across threads.
struct ModelPackage {
  std::string dir;
  ModelConfig config;
  SafetensorsFile weights;
  std::string fingerprint;  // "sha256:" + hex sha256 of manifest.json
};

// Reads dir/manifest.json, then checks each listed file's presence
// (NOT_FOUND), size and sha256 (DATA_LOSS: "model.safetensors is truncated:
// N bytes, manifest records M", "checksum mismatch for ..."), then parses
// config.json (messages start "config.json: ") and model.safetensors
// (messages start "model.safetensors: "). A manifest that is missing, not
// the expected schema, or lists other files is refused naming manifest.json.
// The tensors are not compared with the model here: see ValidateTensors.
absl::StatusOr<ModelPackage> ReadModelPackage(const std::string& dir);

// Reports (INVALID_ARGUMENT) the first problem, checking in this order over
// the whole list: a missing tensor, an unexpected tensor, a dtype other than
// F32, a wrong shape, a non-finite value (with its flat index).
absl::Status ValidateTensors(const SafetensorsFile& weights,
                             absl::Span<const ExpectedTensor> expected);

// Creates dir (and parents) and writes config.json (config.ToJson()),
// model.safetensors (metadata {"format": "gcvla", "config_name": name}) and
// manifest.json. Byte-deterministic: the same inputs give the same files and
// fingerprint. Refuses (INVALID_ARGUMENT) a config that ModelConfig::FromJson
// would refuse, duplicate tensor names, or data that does not match a shape.
// Each file is written to a temporary name and renamed, the manifest last.
absl::Status WriteModelPackage(const std::string& dir,
                               const ModelConfig& config,
                               const std::vector<TensorToWrite>& tensors);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_MODEL_PACKAGE_H_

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

// A tensor the model needs: its module path and shape (stored as F32, BF16
// or F16; the loader converts it to the serving precision).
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

// What a package may make its reader open and hold.
struct PackageReadOptions {
  // Every file must resolve (symlinks followed) inside this directory;
  // empty: the package directory itself. A repository passes its root.
  std::string root;
  // Most bytes of F32 weights (4 x config.ParameterCount()) a package may
  // need; its load holds about twice this at its peak (the file's bytes
  // and the tensors built from them).
  uint64_t max_model_bytes = uint64_t{2} << 30;
  // Most bytes of manifest.json and of config.json.
  uint64_t max_manifest_bytes = 64 << 10;
  uint64_t max_config_bytes = 1 << 20;
};

// Reads dir/manifest.json, then config.json and model.safetensors, each
// opened as a ContainedFile (models/package/contained_file.h: inside
// options.root, a regular file, bounded) and its size compared with the
// manifest before it is read (DATA_LOSS: "model.safetensors is truncated:
// N bytes, manifest records M"), then its sha256 ("checksum mismatch for
// ..."). config.json is parsed (messages start "config.json: "), the
// parameters it implies are checked against options.max_model_bytes, and
// the weights' recorded size is checked against options.max_model_bytes
// before model.safetensors is read (messages start "model.safetensors: "). A
// manifest that is missing, not the expected schema, or lists other files is
// refused naming manifest.json. The tensors are not compared with the model
// here: see ValidateTensors.
absl::StatusOr<ModelPackage> ReadModelPackage(
    const std::string& dir, const PackageReadOptions& options);
absl::StatusOr<ModelPackage> ReadModelPackage(const std::string& dir);

// INVALID_ARGUMENT unless the weights' tensors hold exactly as many values
// as the config implies parameters (config.ParameterCount()), whatever
// their dtypes: the check a loader makes before it builds (allocates) the
// modules of that config.
absl::Status CheckWeightsHoldConfig(const ModelPackage& package);

// Reports (INVALID_ARGUMENT) the first problem, checking in this order over
// the whole list: a missing tensor, an unexpected tensor, a dtype other than
// F32, BF16 or F16, a wrong shape, a non-finite value (with its flat index).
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

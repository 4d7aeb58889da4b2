// manifest.json, the table of contents of a model package: the format tag,
// its version, and the size and sha256 of each file the package holds
// (config.json and model.safetensors, nothing else). ReadModelPackage
// verifies the files against it; its sha256 is the model fingerprint.
#ifndef GCVLA_MODELS_PACKAGE_MANIFEST_H_
#define GCVLA_MODELS_PACKAGE_MANIFEST_H_

#include <cstdint>
#include <map>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

inline constexpr char kConfigFile[] = "config.json";
inline constexpr char kWeightsFile[] = "model.safetensors";
inline constexpr char kManifestFile[] = "manifest.json";

struct ManifestEntry {
  uint64_t bytes = 0;
  std::string sha256;  // 64 lowercase hex digits
};
// File name -> entry; exactly kConfigFile and kWeightsFile once parsed.
using Manifest = std::map<std::string, ManifestEntry>;

// INVALID_ARGUMENT starting "manifest.json: " for text that is not JSON, not
// the schema {"format": "gcvla-package", "version": 1, "files": {...}}, or
// lists another set of files.
absl::StatusOr<Manifest> ParseManifest(const std::string& text);

// The manifest of a package made of these two files' bytes (pretty-printed,
// byte-deterministic).
std::string ManifestJson(absl::string_view config_bytes,
                         absl::string_view weights_bytes);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_MANIFEST_H_

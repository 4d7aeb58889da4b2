// manifest.json text -> ParseManifest. An accepted manifest lists exactly
// config.json and model.safetensors, each with a 64-hex-digit sha256.
#include <cstddef>
#include <cstdint>
#include <string>

#include "models/package/manifest.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  const absl::StatusOr<gcvla::Manifest> manifest = gcvla::ParseManifest(text);
  if (!manifest.ok()) {
    gcvla::fuzz::CheckRefusal(manifest.status(), "manifest.json: ");
    return 0;
  }
  FUZZ_CHECK(manifest->size() == 2, "%zu files", manifest->size());
  for (const char* file : {gcvla::kConfigFile, gcvla::kWeightsFile}) {
    const auto it = manifest->find(file);
    FUZZ_CHECK(it != manifest->end(), "%s missing", file);
    FUZZ_CHECK(it->second.sha256.size() == 64, "%s sha256 '%s'", file,
               it->second.sha256.c_str());
  }
  return 0;
}

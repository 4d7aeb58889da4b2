#include "models/package/manifest.h"

#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "models/package/json_depth.h"
#include "models/package/sha256.h"
#include "nlohmann/json.hpp"

namespace gcvla {
namespace {

using Json = nlohmann::json;

constexpr char kManifestFormat[] = "gcvla-package";
constexpr int kManifestVersion = 1;

absl::Status BadManifest(absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(kManifestFile, ": ", what));
}

bool IsLowercaseHex64(const std::string& s) {
  if (s.size() != 64) return false;
  for (char c : s) {
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  }
  return true;
}

absl::StatusOr<ManifestEntry> ParseManifestEntry(const std::string& file,
                                                 const Json& json) {
  const std::string path = absl::StrCat("files.", file);
  if (!json.is_object() || json.size() != 2 || !json.contains("bytes") ||
      !json.contains("sha256")) {
    return BadManifest(path + " must be {\"bytes\": N, \"sha256\": hex}");
  }
  if (!json["bytes"].is_number_unsigned()) {
    return BadManifest(path + ".bytes must be a non-negative integer, got " +
                       json["bytes"].dump());
  }
  if (!json["sha256"].is_string() ||
      !IsLowercaseHex64(json["sha256"].get<std::string>())) {
    return BadManifest(path + ".sha256 must be 64 lowercase hex digits, got " +
                       json["sha256"].dump());
  }
  return ManifestEntry{json["bytes"].get<uint64_t>(),
                       json["sha256"].get<std::string>()};
}

}  // namespace

absl::StatusOr<Manifest> ParseManifest(const std::string& text) {
  if (absl::Status s =
          CheckJsonDepth(text, kMaxPackageJsonDepth, kManifestFile);
      !s.ok()) {
    return s;
  }
  const Json json = Json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded()) return BadManifest("not valid JSON");
  if (!json.is_object()) return BadManifest("not a JSON object");
  for (const auto& [key, value] : json.items()) {
    if (key != "format" && key != "version" && key != "files") {
      return BadManifest(absl::StrCat("unknown key '", key, "'"));
    }
  }
  if (!json.contains("format") || json["format"] != kManifestFormat) {
    return BadManifest(absl::StrCat("format must be \"", kManifestFormat,
                                    "\", got ",
                                    json.value("format", Json()).dump()));
  }
  if (!json.contains("version") || json["version"] != kManifestVersion) {
    return BadManifest(absl::StrCat("version must be ", kManifestVersion,
                                    ", got ",
                                    json.value("version", Json()).dump()));
  }
  if (!json.contains("files") || !json["files"].is_object()) {
    return BadManifest("files must be an object");
  }
  Manifest manifest;
  for (const auto& [file, value] : json["files"].items()) {
    if (file != kConfigFile && file != kWeightsFile) {
      return BadManifest(absl::StrCat("lists unexpected file '", file, "'"));
    }
    absl::StatusOr<ManifestEntry> entry = ParseManifestEntry(file, value);
    if (!entry.ok()) return entry.status();
    manifest[file] = *std::move(entry);
  }
  for (const char* file : {kConfigFile, kWeightsFile}) {
    if (manifest.count(file) == 0) {
      return BadManifest(absl::StrCat("does not list ", file));
    }
  }
  return manifest;
}

std::string ManifestJson(absl::string_view config_bytes,
                         absl::string_view weights_bytes) {
  Json files = Json::object();
  files[kConfigFile] = {{"bytes", config_bytes.size()},
                        {"sha256", Sha256Hex(config_bytes)}};
  files[kWeightsFile] = {{"bytes", weights_bytes.size()},
                         {"sha256", Sha256Hex(weights_bytes)}};
  const Json manifest = {{"format", kManifestFormat},
                         {"version", kManifestVersion},
                         {"files", std::move(files)}};
  return manifest.dump(2) + "\n";
}

}  // namespace gcvla

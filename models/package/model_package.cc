#include "models/package/model_package.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "models/package/contained_file.h"
#include "models/package/half_float.h"
#include "models/package/manifest.h"
#include "models/package/sha256.h"

namespace gcvla {
namespace {

std::string JoinPath(const std::string& dir, absl::string_view file) {
  return (std::filesystem::path(dir) / std::string(file)).string();
}

// Writes to a temporary name, then renames: a reader never sees half a file.
absl::Status WriteFileAtomically(const std::string& path,
                                 absl::string_view bytes) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    out.close();
    if (!out) {
      return absl::InternalError(
          absl::StrCat("cannot write ", tmp, ": ", std::strerror(errno)));
    }
  }
  std::error_code error;
  std::filesystem::rename(tmp, path, error);
  if (error) {
    return absl::InternalError(absl::StrCat("cannot rename ", tmp, " to ", path,
                                            ": ", error.message()));
  }
  return absl::OkStatus();
}

// Reads one listed file: its size is compared with its manifest entry
// before a byte is read, then its sha256.
absl::StatusOr<std::string> ReadVerifiedFile(const std::string& dir,
                                             const std::string& root,
                                             const std::string& file,
                                             const ManifestEntry& entry) {
  absl::StatusOr<ContainedFile> opened =
      ContainedFile::Open(JoinPath(dir, file), root, file);
  if (!opened.ok()) return opened.status();
  if (opened->size_bytes() < entry.bytes) {
    return absl::DataLossError(
        absl::StrCat(file, " is truncated: ", opened->size_bytes(),
                     " bytes, manifest records ", entry.bytes));
  }
  if (opened->size_bytes() > entry.bytes) {
    return absl::DataLossError(absl::StrCat(file, " has ", opened->size_bytes(),
                                            " bytes, manifest records ",
                                            entry.bytes));
  }
  absl::StatusOr<std::string> bytes = opened->Read(entry.bytes);
  if (!bytes.ok()) return bytes.status();
  const std::string sha256 = Sha256Hex(*bytes);
  if (sha256 != entry.sha256) {
    return absl::DataLossError(absl::StrCat("checksum mismatch for ", file,
                                            ": manifest sha256 ", entry.sha256,
                                            ", file sha256 ", sha256));
  }
  return bytes;
}

// Before any weight is read or tensor allocated: the parameters the config
// implies fit the budget, and the weights file is no larger than they and
// a safetensors header can be.
absl::Status CheckWeightsBudget(const ModelConfig& config,
                                const ManifestEntry& weights,
                                uint64_t max_model_bytes) {
  const uint64_t parameters = config.ParameterCount();
  const uint64_t tensor_bytes = parameters * sizeof(float);
  if (tensor_bytes > max_model_bytes) {
    return absl::ResourceExhaustedError(absl::StrCat(
        kConfigFile, ": its sizes imply ", parameters, " parameters (",
        tensor_bytes,
        " bytes of F32 weights), more than max_model_bytes=", max_model_bytes));
  }
  const uint64_t most_bytes = max_model_bytes + 8 + kMaxSafetensorsHeaderBytes;
  if (weights.bytes > most_bytes) {
    return absl::ResourceExhaustedError(absl::StrCat(
        kManifestFile, ": records ", weights.bytes, " bytes for ", kWeightsFile,
        ", more than max_model_bytes=", max_model_bytes,
        " and a header can take (", most_bytes, ")"));
  }
  return absl::OkStatus();
}

// A BF16/F16 tensor to write whose finite values all stay finite when
// rounded to its dtype.
absl::Status CheckDtypeHoldsValues(const TensorToWrite& t) {
  if (!IsFloatingDtype(t.dtype)) {
    return absl::InvalidArgumentError(
        absl::StrCat("tensor '", t.name, "' has dtype '", t.dtype,
                     "', expected F32, BF16 or F16"));
  }
  if (t.dtype == "F32") return absl::OkStatus();
  const bool bf16 = t.dtype == "BF16";
  for (size_t i = 0; i < t.data.size(); ++i) {
    const float value = t.data[i];
    const float rounded = bf16 ? Bf16BitsToFloat(FloatToBf16Bits(value))
                               : F16BitsToFloat(FloatToF16Bits(value));
    if (std::isfinite(value) && !std::isfinite(rounded)) {
      return absl::InvalidArgumentError(
          absl::StrCat("tensor '", t.name, "' value ", value, " at flat index ",
                       i, " overflows ", t.dtype));
    }
  }
  return absl::OkStatus();
}

absl::Status CheckTensorsToWrite(const std::vector<TensorToWrite>& tensors) {
  std::set<std::string> names;
  for (const TensorToWrite& t : tensors) {
    if (!names.insert(t.name).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("tensor '", t.name, "' is listed twice"));
    }
    uint64_t numel = 1;
    for (int64_t dim : t.shape) {
      if (dim < 0) {
        return absl::InvalidArgumentError(
            absl::StrCat("tensor '", t.name, "' has negative dimension in ",
                         ShapeToString(t.shape)));
      }
      if (__builtin_mul_overflow(numel, static_cast<uint64_t>(dim), &numel)) {
        return absl::InvalidArgumentError(
            absl::StrCat("tensor '", t.name, "' shape ", ShapeToString(t.shape),
                         " is too large"));
      }
    }
    if (numel != t.data.size()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "tensor '", t.name, "' has ", t.data.size(), " values but shape ",
          ShapeToString(t.shape), " holds ", numel));
    }
    if (absl::Status s = CheckDtypeHoldsValues(t); !s.ok()) return s;
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<ModelPackage> ReadModelPackage(const std::string& dir) {
  return ReadModelPackage(dir, PackageReadOptions());
}

absl::StatusOr<ModelPackage> ReadModelPackage(
    const std::string& dir, const PackageReadOptions& options) {
  const std::string root = options.root.empty() ? dir : options.root;
  absl::StatusOr<std::string> manifest_bytes =
      ReadContainedFile(JoinPath(dir, kManifestFile), root,
                        options.max_manifest_bytes, kManifestFile);
  if (!manifest_bytes.ok()) return manifest_bytes.status();
  absl::StatusOr<Manifest> manifest = ParseManifest(*manifest_bytes);
  if (!manifest.ok()) return manifest.status();

  const ManifestEntry& config_entry = manifest->at(kConfigFile);
  if (config_entry.bytes > options.max_config_bytes) {
    return absl::InvalidArgumentError(absl::StrCat(
        kManifestFile, ": records ", config_entry.bytes, " bytes for ",
        kConfigFile, ", more than the ", options.max_config_bytes, " allowed"));
  }
  absl::StatusOr<std::string> config_bytes =
      ReadVerifiedFile(dir, root, kConfigFile, config_entry);
  if (!config_bytes.ok()) return config_bytes.status();
  // FromJson's messages already start with "config.json: ".
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(*config_bytes);
  if (!config.ok()) return config.status();
  if (absl::Status s = CheckWeightsBudget(*config, manifest->at(kWeightsFile),
                                          options.max_model_bytes);
      !s.ok()) {
    return s;
  }
  absl::StatusOr<std::string> weights_bytes =
      ReadVerifiedFile(dir, root, kWeightsFile, manifest->at(kWeightsFile));
  if (!weights_bytes.ok()) return weights_bytes.status();
  absl::StatusOr<SafetensorsFile> weights =
      ParseSafetensors(*std::move(weights_bytes), kWeightsFile);
  if (!weights.ok()) return weights.status();

  ModelPackage package;
  package.dir = dir;
  package.config = *std::move(config);
  package.weights = *std::move(weights);
  package.fingerprint = "sha256:" + Sha256Hex(*manifest_bytes);
  return package;
}

absl::Status CheckWeightsHoldConfig(const ModelPackage& package) {
  const uint64_t parameters = package.config.ParameterCount();
  // Elements, not bytes: F32, BF16 and F16 tensors all load.
  uint64_t tensor_values = 0;
  for (const TensorEntry& entry : package.weights.entries()) {
    // Inside the file (no overflow); the dtype is known (size > 0).
    tensor_values +=
        (entry.end - entry.begin) / SafetensorsDtypeSize(entry.dtype);
  }
  if (tensor_values != parameters) {
    return absl::InvalidArgumentError(absl::StrCat(
        kWeightsFile, ": holds ", tensor_values, " tensor values, but ",
        kConfigFile, " implies ", parameters, " parameters"));
  }
  return absl::OkStatus();
}

absl::Status ValidateTensors(const SafetensorsFile& weights,
                             absl::Span<const ExpectedTensor> expected) {
  std::set<absl::string_view> expected_names;
  for (const ExpectedTensor& e : expected) {
    if (!expected_names.insert(e.name).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("expected tensor list names '", e.name, "' twice"));
    }
  }
  for (const ExpectedTensor& e : expected) {
    if (weights.Find(e.name) == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("missing tensor '", e.name, "'"));
    }
  }
  for (const TensorEntry& entry : weights.entries()) {
    if (expected_names.count(entry.name) == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("unexpected tensor '", entry.name, "'"));
    }
  }
  for (const ExpectedTensor& e : expected) {
    const TensorEntry& entry = *weights.Find(e.name);
    if (!IsFloatingDtype(entry.dtype)) {
      return absl::InvalidArgumentError(
          absl::StrCat("tensor '", e.name, "' has dtype ", entry.dtype,
                       ", expected F32, BF16 or F16"));
    }
  }
  for (const ExpectedTensor& e : expected) {
    const TensorEntry& entry = *weights.Find(e.name);
    if (entry.shape != e.shape) {
      return absl::InvalidArgumentError(absl::StrCat(
          "tensor '", e.name, "' has shape ", ShapeToString(entry.shape),
          ", expected ", ShapeToString(e.shape)));
    }
  }
  for (const ExpectedTensor& e : expected) {
    const TensorEntry& entry = *weights.Find(e.name);
    // F32 values are read in place; BF16 and F16 ones widened first.
    const std::vector<float> widened =
        entry.dtype == "F32" ? std::vector<float>() : weights.ToF32(entry);
    const absl::Span<const float> values = entry.dtype == "F32"
                                               ? weights.F32(entry)
                                               : absl::MakeConstSpan(widened);
    for (size_t i = 0; i < values.size(); ++i) {
      if (std::isfinite(values[i])) continue;
      const char* kind =
          std::isnan(values[i]) ? "nan" : (values[i] > 0 ? "inf" : "-inf");
      return absl::InvalidArgumentError(
          absl::StrCat("tensor '", e.name, "' has a non-finite value (", kind,
                       ") at flat index ", i));
    }
  }
  return absl::OkStatus();
}

absl::Status WriteModelPackage(const std::string& dir,
                               const ModelConfig& config,
                               const std::vector<TensorToWrite>& tensors) {
  const std::string config_bytes = config.ToJson();
  if (absl::StatusOr<ModelConfig> check = ModelConfig::FromJson(config_bytes);
      !check.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "refusing to write package ", dir, ": ", check.status().message()));
  }
  if (absl::Status s = CheckTensorsToWrite(tensors); !s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("refusing to write package ", dir, ": ", s.message()));
  }
  std::error_code error;
  std::filesystem::create_directories(dir, error);
  if (error) {
    return absl::InternalError(
        absl::StrCat("cannot create ", dir, ": ", error.message()));
  }
  const std::string weights_bytes = SerializeSafetensors(
      tensors, {{"format", "gcvla"}, {"config_name", config.name}});
  const std::string manifest_bytes = ManifestJson(config_bytes, weights_bytes);
  const std::pair<const char*, absl::string_view> files[] = {
      {kConfigFile, config_bytes},
      {kWeightsFile, weights_bytes},
      {kManifestFile, manifest_bytes}};
  for (const auto& [file, bytes] : files) {
    if (absl::Status s = WriteFileAtomically(JoinPath(dir, file), bytes);
        !s.ok()) {
      return s;
    }
  }
  return absl::OkStatus();
}

}  // namespace gcvla

// Reader and writer for the standard safetensors format: an 8-byte
// little-endian header length N, N bytes of JSON header naming each tensor's
// dtype, shape and [begin, end) byte range in the data section, then the raw
// little-endian data. Nothing here depends on torch, so a package can be
// checked and inspected without loading the model.
#ifndef GCVLA_MODELS_PACKAGE_SAFETENSORS_H_
#define GCVLA_MODELS_PACKAGE_SAFETENSORS_H_

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"

namespace gcvla {

// The longest header ParseSafetensors accepts (the reference
// implementation's bound: 100 MB).
inline constexpr uint64_t kMaxSafetensorsHeaderBytes = 100'000'000;

// One tensor as the header describes it. begin/end are byte offsets relative
// to the start of the data section (after the header), end exclusive.
struct TensorEntry {
  std::string name;
  std::string dtype;  // "F32", "F16", "BF16", "I64", ...
  std::vector<int64_t> shape;
  uint64_t begin = 0;
  uint64_t end = 0;
};

// A parsed safetensors file: owns the file bytes and the header's entries
// (sorted by name) and metadata; every entry was checked against the file's
// bounds by ParseSafetensors, so lookups never read out of range.
// Immutable after parsing; copies share the bytes; safe to read from any
// number of threads.
class SafetensorsFile {
 public:
  SafetensorsFile() = default;  // no tensors, no metadata

  const std::vector<TensorEntry>& entries() const { return entries_; }
  const std::map<std::string, std::string>& metadata() const {
    return metadata_;
  }
  // nullptr when the file holds no tensor of that name.
  const TensorEntry* Find(absl::string_view name) const;
  // The values of an F32 tensor of this file (looked up by entry.name);
  // empty when the file has no such tensor or its dtype is not F32.
  absl::Span<const float> F32(const TensorEntry& entry) const;
  // The values of an F32, BF16 or F16 tensor of this file widened to float
  // (exactly: every bf16 and binary16 value is a float); empty when the
  // file has no such tensor or its dtype is none of those.
  std::vector<float> ToF32(const TensorEntry& entry) const;
  // The tensor's bytes, whatever its dtype; empty when not in this file.
  absl::string_view RawData(const TensorEntry& entry) const;

 private:
  friend absl::StatusOr<SafetensorsFile> ParseSafetensors(
      std::string bytes, absl::string_view file_label);

  // Shared so copies stay cheap and pointers into it stay valid when the
  // SafetensorsFile is moved (a moved std::string may relocate its buffer).
  std::shared_ptr<const std::string> bytes_;
  uint64_t data_start_ = 0;  // 8 + header length
  std::vector<TensorEntry> entries_;
  std::map<std::string, std::string> metadata_;
  // Copies of F32 tensors whose bytes do not sit on a 4-byte boundary (the
  // format does not require alignment); keyed by tensor name.
  std::map<std::string, std::vector<float>> realigned_;
};

// Parses and checks a whole file. The error (INVALID_ARGUMENT) starts with
// file_label and names the problem: a file shorter than 8 bytes, "truncated"
// (header or a tensor's bytes beyond the file), "bad header" (not JSON, not
// an object, an entry missing dtype/shape/data_offsets), an unknown dtype, a
// negative dimension, end < begin, a byte length that is not numel x dtype
// size, or two tensors overlapping.
absl::StatusOr<SafetensorsFile> ParseSafetensors(std::string bytes,
                                                 absl::string_view file_label);

// Bytes per element of a dtype the format defines ("F32": 4); 0 for any
// other string.
int SafetensorsDtypeSize(absl::string_view dtype);

// The dtypes a model's weights may be stored in: F32, BF16 and F16.
bool IsFloatingDtype(absl::string_view dtype);

struct TensorToWrite {
  std::string name;
  std::vector<int64_t> shape;
  std::vector<float> data;  // row-major, numel(shape) values
  // How the values are stored: "F32", or "BF16"/"F16" (rounded to nearest
  // even; see models/package/half_float.h).
  std::string dtype = "F32";
};

// Serializes tensors (each in its dtype) deterministically: data laid out in
// name order, header JSON compact with sorted keys and space-padded to a
// multiple of 8 bytes (as the reference implementation does), "__metadata__"
// omitted when empty. Same input, byte-identical output. Precondition: names
// are unique and each data.size() equals the product of its shape
// (WriteModelPackage checks this); otherwise ParseSafetensors refuses the
// result.
std::string SerializeSafetensors(
    const std::vector<TensorToWrite>& tensors,
    const std::map<std::string, std::string>& metadata);

// "[4,3]"; "[]" for a scalar. The form used in every shape message.
std::string ShapeToString(absl::Span<const int64_t> shape);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_SAFETENSORS_H_

#include "models/package/safetensors.h"

#include <algorithm>
#include <cstring>
#include <limits>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "models/package/half_float.h"
#include "models/package/json_depth.h"
#include "nlohmann/json.hpp"

namespace gcvla {

// Tensor bytes are copied to and from floats with memcpy, which is only the
// safetensors (little-endian IEEE-754) layout on such a host.
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "safetensors data is little-endian; big-endian hosts need a "
              "byte swap that is not implemented");
static_assert(std::numeric_limits<float>::is_iec559 && sizeof(float) == 4,
              "F32 tensors assume IEEE-754 binary32 floats");

namespace {

using Json = nlohmann::json;

// A length beyond kMaxSafetensorsHeaderBytes is a corrupt prefix, not a
// real header.
constexpr uint64_t kMaxHeaderBytes = kMaxSafetensorsHeaderBytes;

}  // namespace

// Bytes per element of every dtype the format defines.
int SafetensorsDtypeSize(absl::string_view dtype) {
  static const auto* const kSizes = new std::map<std::string, int, std::less<>>{
      {"BOOL", 1}, {"U8", 1},  {"I8", 1},  {"F8_E4M3", 1}, {"F8_E5M2", 1},
      {"I16", 2},  {"U16", 2}, {"F16", 2}, {"BF16", 2},    {"I32", 4},
      {"U32", 4},  {"F32", 4}, {"I64", 8}, {"U64", 8},     {"F64", 8}};
  auto it = kSizes->find(dtype);
  return it == kSizes->end() ? 0 : it->second;
}

bool IsFloatingDtype(absl::string_view dtype) {
  return dtype == "F32" || dtype == "BF16" || dtype == "F16";
}

namespace {

absl::Status Refuse(absl::string_view label, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(label, ": ", what));
}

uint64_t ReadLittleEndianU64(const char* p) {
  uint64_t value;
  std::memcpy(&value, p, sizeof(value));
  return value;
}

// Checks the shape and returns its element count.
absl::StatusOr<uint64_t> CheckedNumel(const TensorEntry& entry,
                                      absl::string_view label) {
  uint64_t numel = 1;
  for (int64_t dim : entry.shape) {
    if (dim < 0) {
      return Refuse(
          label,
          absl::StrCat("tensor '", entry.name, "' has negative dimension ", dim,
                       " in shape ", ShapeToString(entry.shape)));
    }
    if (__builtin_mul_overflow(numel, static_cast<uint64_t>(dim), &numel)) {
      return Refuse(label, absl::StrCat("tensor '", entry.name, "' shape ",
                                        ShapeToString(entry.shape),
                                        " has more than 2^64 elements"));
    }
  }
  return numel;
}

absl::StatusOr<TensorEntry> ParseEntry(const std::string& name,
                                       const Json& json,
                                       absl::string_view label) {
  const std::string bad = absl::StrCat("bad header: tensor '", name, "' ");
  if (!json.is_object()) return Refuse(label, bad + "is not an object");
  for (const char* key : {"dtype", "shape", "data_offsets"}) {
    if (!json.contains(key)) return Refuse(label, bad + "has no " + key);
  }
  TensorEntry entry;
  entry.name = name;
  const Json& dtype = json["dtype"];
  const Json& shape = json["shape"];
  const Json& offsets = json["data_offsets"];
  if (!dtype.is_string()) return Refuse(label, bad + "dtype is not a string");
  entry.dtype = dtype.get<std::string>();
  if (!shape.is_array()) return Refuse(label, bad + "shape is not an array");
  for (const Json& dim : shape) {
    if (!dim.is_number_integer()) {
      return Refuse(label, bad + "shape has a non-integer " + dim.dump());
    }
    entry.shape.push_back(dim.get<int64_t>());
  }
  if (!offsets.is_array() || offsets.size() != 2 ||
      !offsets[0].is_number_unsigned() || !offsets[1].is_number_unsigned()) {
    return Refuse(label, bad +
                             "data_offsets must be two non-negative "
                             "integers, got " +
                             offsets.dump());
  }
  entry.begin = offsets[0].get<uint64_t>();
  entry.end = offsets[1].get<uint64_t>();
  return entry;
}

// Checks what an entry says about itself: known dtype, non-negative shape,
// ordered offsets and a byte length that matches shape x dtype.
absl::Status CheckEntry(const TensorEntry& entry, absl::string_view label) {
  const int dtype_size = SafetensorsDtypeSize(entry.dtype);
  if (dtype_size == 0) {
    return Refuse(label,
                  absl::StrCat("tensor '", entry.name, "' has unknown dtype '",
                               entry.dtype, "'"));
  }
  absl::StatusOr<uint64_t> numel = CheckedNumel(entry, label);
  if (!numel.ok()) return numel.status();
  if (entry.end < entry.begin) {
    return Refuse(label, absl::StrCat("tensor '", entry.name,
                                      "' has data_offsets [", entry.begin, ", ",
                                      entry.end, "]: end before begin"));
  }
  uint64_t expected_bytes = 0;
  if (__builtin_mul_overflow(*numel, static_cast<uint64_t>(dtype_size),
                             &expected_bytes) ||
      entry.end - entry.begin != expected_bytes) {
    return Refuse(
        label,
        absl::StrCat("tensor '", entry.name, "' has ", entry.end - entry.begin,
                     " bytes but shape ", ShapeToString(entry.shape), " of ",
                     entry.dtype, " needs ", *numel, " x ", dtype_size));
  }
  return absl::OkStatus();
}

// Every tensor inside the data section, and no two sharing a byte.
absl::Status CheckLayout(const std::vector<TensorEntry>& entries,
                         uint64_t data_bytes, absl::string_view label) {
  std::vector<const TensorEntry*> by_offset;
  for (const TensorEntry& entry : entries) {
    if (entry.end > data_bytes) {
      return Refuse(
          label, absl::StrCat("truncated: tensor '", entry.name,
                              "' needs bytes [", entry.begin, ", ", entry.end,
                              ") but data section has ", data_bytes));
    }
    if (entry.end > entry.begin) by_offset.push_back(&entry);
  }
  std::sort(by_offset.begin(), by_offset.end(),
            [](const TensorEntry* a, const TensorEntry* b) {
              return a->begin < b->begin;
            });
  for (size_t i = 1; i < by_offset.size(); ++i) {
    const TensorEntry& prev = *by_offset[i - 1];
    const TensorEntry& next = *by_offset[i];
    if (next.begin < prev.end) {
      return Refuse(
          label, absl::StrCat("tensors '", prev.name, "' [", prev.begin, ", ",
                              prev.end, ") and '", next.name, "' [", next.begin,
                              ", ", next.end, ") overlap"));
    }
  }
  return absl::OkStatus();
}

absl::Status ParseMetadata(const Json& json, absl::string_view label,
                           std::map<std::string, std::string>* metadata) {
  if (!json.is_object()) {
    return Refuse(label, "bad header: __metadata__ is not an object");
  }
  for (const auto& [key, value] : json.items()) {
    if (!value.is_string()) {
      return Refuse(label, absl::StrCat("bad header: __metadata__ value of '",
                                        key, "' is not a string"));
    }
    (*metadata)[key] = value.get<std::string>();
  }
  return absl::OkStatus();
}

// Parses the header JSON into entries (sorted by name) and metadata.
absl::Status ParseHeader(absl::string_view header_text, absl::string_view label,
                         std::vector<TensorEntry>* entries,
                         std::map<std::string, std::string>* metadata) {
  if (absl::Status s = CheckJsonDepth(header_text, kMaxPackageJsonDepth,
                                      absl::StrCat(label, ": bad header"));
      !s.ok()) {
    return s;
  }
  Json header = Json::parse(header_text, nullptr, /*allow_exceptions=*/false);
  if (header.is_discarded()) return Refuse(label, "bad header: not valid JSON");
  if (!header.is_object()) {
    return Refuse(label, "bad header: not a JSON object");
  }
  for (const auto& [name, value] : header.items()) {
    if (name == "__metadata__") {
      if (absl::Status s = ParseMetadata(value, label, metadata); !s.ok()) {
        return s;
      }
      continue;
    }
    absl::StatusOr<TensorEntry> entry = ParseEntry(name, value, label);
    if (!entry.ok()) return entry.status();
    if (absl::Status s = CheckEntry(*entry, label); !s.ok()) return s;
    entries->push_back(*std::move(entry));
  }
  // nlohmann::json objects iterate in key order, so entries arrive sorted.
  return absl::OkStatus();
}

// t's values in t.dtype: F32 as they are, BF16/F16 rounded.
void AppendData(const TensorToWrite& t, std::string* out) {
  if (t.dtype == "F32") {
    out->append(reinterpret_cast<const char*>(t.data.data()),
                t.data.size() * sizeof(float));
    return;
  }
  const bool bf16 = t.dtype == "BF16";
  for (float value : t.data) {
    const uint16_t bits = bf16 ? FloatToBf16Bits(value) : FloatToF16Bits(value);
    out->append(reinterpret_cast<const char*>(&bits), sizeof(bits));
  }
}

}  // namespace

std::string ShapeToString(absl::Span<const int64_t> shape) {
  return absl::StrCat("[", absl::StrJoin(shape, ","), "]");
}

const TensorEntry* SafetensorsFile::Find(absl::string_view name) const {
  auto it = std::lower_bound(
      entries_.begin(), entries_.end(), name,
      [](const TensorEntry& e, absl::string_view n) { return e.name < n; });
  return it != entries_.end() && it->name == name ? &*it : nullptr;
}

absl::string_view SafetensorsFile::RawData(const TensorEntry& entry) const {
  const TensorEntry* own = Find(entry.name);
  if (own == nullptr) return {};
  return absl::string_view(*bytes_).substr(data_start_ + own->begin,
                                           own->end - own->begin);
}

absl::Span<const float> SafetensorsFile::F32(const TensorEntry& entry) const {
  const TensorEntry* own = Find(entry.name);
  if (own == nullptr || own->dtype != "F32") return {};
  if (auto it = realigned_.find(own->name); it != realigned_.end()) {
    return it->second;
  }
  absl::string_view raw = RawData(*own);
  return absl::Span<const float>(reinterpret_cast<const float*>(raw.data()),
                                 raw.size() / sizeof(float));
}

std::vector<float> SafetensorsFile::ToF32(const TensorEntry& entry) const {
  const TensorEntry* own = Find(entry.name);
  if (own == nullptr) return {};
  if (own->dtype == "F32") {
    const absl::Span<const float> values = F32(*own);
    return std::vector<float>(values.begin(), values.end());
  }
  if (own->dtype != "BF16" && own->dtype != "F16") return {};
  const absl::string_view raw = RawData(*own);
  std::vector<float> values(raw.size() / 2);
  const bool bf16 = own->dtype == "BF16";
  for (size_t i = 0; i < values.size(); ++i) {
    uint16_t bits;
    std::memcpy(&bits, raw.data() + 2 * i, sizeof(bits));
    values[i] = bf16 ? Bf16BitsToFloat(bits) : F16BitsToFloat(bits);
  }
  return values;
}

absl::StatusOr<SafetensorsFile> ParseSafetensors(std::string bytes,
                                                 absl::string_view file_label) {
  if (bytes.size() < 8) {
    return Refuse(
        file_label,
        absl::StrCat("file is ", bytes.size(),
                     " bytes, shorter than the 8-byte header length"));
  }
  const uint64_t header_bytes = ReadLittleEndianU64(bytes.data());
  if (header_bytes > bytes.size() - 8) {
    return Refuse(
        file_label,
        absl::StrCat("truncated: header length ", header_bytes, " but only ",
                     bytes.size() - 8, " bytes follow the length prefix"));
  }
  if (header_bytes > kMaxHeaderBytes) {
    return Refuse(file_label, absl::StrCat("bad header: length ", header_bytes,
                                           " exceeds ", kMaxHeaderBytes));
  }
  SafetensorsFile file;
  file.data_start_ = 8 + header_bytes;
  absl::string_view header_text(bytes.data() + 8, header_bytes);
  if (absl::Status s =
          ParseHeader(header_text, file_label, &file.entries_, &file.metadata_);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = CheckLayout(file.entries_,
                                   bytes.size() - file.data_start_, file_label);
      !s.ok()) {
    return s;
  }
  file.bytes_ = std::make_shared<const std::string>(std::move(bytes));
  for (const TensorEntry& entry : file.entries_) {
    const char* p = file.bytes_->data() + file.data_start_ + entry.begin;
    if (entry.dtype != "F32" ||
        reinterpret_cast<uintptr_t>(p) % alignof(float) == 0) {
      continue;
    }
    std::vector<float>& copy = file.realigned_[entry.name];
    copy.resize((entry.end - entry.begin) / sizeof(float));
    std::memcpy(copy.data(), p, entry.end - entry.begin);
  }
  return file;
}

std::string SerializeSafetensors(
    const std::vector<TensorToWrite>& tensors,
    const std::map<std::string, std::string>& metadata) {
  std::vector<const TensorToWrite*> sorted;
  for (const TensorToWrite& t : tensors) sorted.push_back(&t);
  std::sort(sorted.begin(), sorted.end(),
            [](const TensorToWrite* a, const TensorToWrite* b) {
              return a->name < b->name;
            });
  Json header = Json::object();
  uint64_t offset = 0;
  for (const TensorToWrite* t : sorted) {
    const uint64_t size = t->data.size() * SafetensorsDtypeSize(t->dtype);
    header[t->name] = {{"dtype", t->dtype},
                       {"shape", t->shape},
                       {"data_offsets", {offset, offset + size}}};
    offset += size;
  }
  if (!metadata.empty()) header["__metadata__"] = metadata;
  std::string header_text = header.dump();
  header_text.append((8 - header_text.size() % 8) % 8, ' ');

  std::string out(8, '\0');
  const uint64_t header_bytes = header_text.size();
  std::memcpy(out.data(), &header_bytes, sizeof(header_bytes));
  out.reserve(8 + header_text.size() + offset);
  out += header_text;
  for (const TensorToWrite* t : sorted) AppendData(*t, &out);
  return out;
}

}  // namespace gcvla

#include "server/episode_state_codec.h"

#include <cmath>
#include <cstring>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "models/package/sha256.h"

namespace gcvla {
namespace {

constexpr char kMagic[4] = {'G', 'C', 'E', 'S'};
constexpr size_t kChecksumBytes = 32;
// magic + version + fingerprint length + step + count + checksum.
constexpr size_t kMinBlobBytes = 4 + 2 + 2 + 8 + 4 + kChecksumBytes;

// Raw 32-byte digest (Sha256Hex gives lowercase hex).
std::string Sha256Raw(absl::string_view bytes) {
  return absl::HexStringToBytes(Sha256Hex(bytes));
}

void PutLittleEndian(uint64_t value, int bytes, std::string* out) {
  for (int i = 0; i < bytes; ++i) {
    out->push_back(static_cast<char>((value >> (8 * i)) & 0xff));
  }
}

uint64_t GetLittleEndian(absl::string_view data, size_t offset, int bytes) {
  uint64_t value = 0;
  for (int i = 0; i < bytes; ++i) {
    value |= uint64_t{static_cast<unsigned char>(data[offset + i])} << (8 * i);
  }
  return value;
}

float FloatFromBits(uint32_t bits) {
  float value;
  std::memcpy(&value, &bits, sizeof(value));
  return value;
}

uint32_t BitsFromFloat(float value) {
  uint32_t bits;
  std::memcpy(&bits, &value, sizeof(bits));
  return bits;
}

absl::Status BlobError(absl::string_view message) {
  return absl::InvalidArgumentError(absl::StrCat("state.blob: ", message));
}

// Where the variable-length parts of a blob lie, from its header alone.
struct BlobLayout {
  size_t fingerprint_bytes = 0;
  size_t step_offset = 0;
  uint64_t count = 0;
  uint64_t total_bytes = 0;  // including the checksum
};

// Checks magic, version and that the blob is exactly as long as its header
// says; fills `layout`.
absl::Status ReadLayout(absl::string_view blob, BlobLayout* layout) {
  if (blob.size() < kMinBlobBytes) {
    return BlobError(absl::StrCat("too short: ", blob.size(),
                                  " bytes, an episode state has at least ",
                                  kMinBlobBytes));
  }
  if (std::memcmp(blob.data(), kMagic, sizeof(kMagic)) != 0) {
    return BlobError("bad magic: not an episode state written by gcvla-serve");
  }
  const uint64_t version = GetLittleEndian(blob, 4, 2);
  if (version != EpisodeStateCodec::kVersion) {
    return BlobError(absl::StrCat("unsupported episode state version ", version,
                                  " (this server reads version ",
                                  EpisodeStateCodec::kVersion, ")"));
  }
  layout->fingerprint_bytes = GetLittleEndian(blob, 6, 2);
  layout->step_offset = 8 + layout->fingerprint_bytes;
  // The count field sits after the step; the header is too short for it
  // when the fingerprint length is bogus.
  if (blob.size() < layout->step_offset + 12 + kChecksumBytes) {
    return BlobError(absl::StrCat("truncated: ", blob.size(),
                                  " bytes, the fingerprint length alone needs ",
                                  layout->step_offset + 12 + kChecksumBytes));
  }
  layout->count = GetLittleEndian(blob, layout->step_offset + 8, 4);
  layout->total_bytes =
      layout->step_offset + 12 + 4 * layout->count + kChecksumBytes;
  if (blob.size() < layout->total_bytes) {
    return BlobError(absl::StrCat("truncated: ", blob.size(),
                                  " bytes, its header describes ",
                                  layout->total_bytes));
  }
  if (blob.size() > layout->total_bytes) {
    return BlobError(absl::StrCat(blob.size() - layout->total_bytes,
                                  " trailing bytes after the checksum"));
  }
  return absl::OkStatus();
}

}  // namespace

EpisodeStateCodec::EpisodeStateCodec(std::string model_fingerprint,
                                     int h_flow_dim)
    : model_fingerprint_(std::move(model_fingerprint)),
      h_flow_dim_(h_flow_dim) {}

std::string EpisodeStateCodec::Encode(const FlowHistory& history) const {
  std::string blob(kMagic, sizeof(kMagic));
  PutLittleEndian(kVersion, 2, &blob);
  // Fingerprints are "sha256:" + 64 hex characters, far below the u16 limit.
  PutLittleEndian(model_fingerprint_.size(), 2, &blob);
  blob.append(model_fingerprint_);
  PutLittleEndian(static_cast<uint64_t>(history.step), 8, &blob);
  PutLittleEndian(history.h_flow.size(), 4, &blob);
  for (float value : history.h_flow) {
    PutLittleEndian(BitsFromFloat(value), 4, &blob);
  }
  blob.append(Sha256Raw(blob));
  return blob;
}

absl::StatusOr<FlowHistory> EpisodeStateCodec::Decode(
    absl::string_view blob) const {
  if (blob.empty()) return FlowHistory{};
  BlobLayout layout;
  if (absl::Status s = ReadLayout(blob, &layout); !s.ok()) return s;
  const size_t body_bytes = layout.total_bytes - kChecksumBytes;
  if (Sha256Raw(blob.substr(0, body_bytes)) != blob.substr(body_bytes)) {
    return BlobError(
        "checksum mismatch: the episode state was corrupted or "
        "edited; send next_state back unchanged");
  }
  const absl::string_view fingerprint =
      blob.substr(8, layout.fingerprint_bytes);
  if (fingerprint != model_fingerprint_) {
    return absl::FailedPreconditionError(absl::StrCat(
        "state.blob: episode state is from model ", fingerprint,
        ", this server runs ", model_fingerprint_, "; start a new episode"));
  }
  FlowHistory history;
  history.step =
      static_cast<int64_t>(GetLittleEndian(blob, layout.step_offset, 8));
  if (history.step < 0) {
    return BlobError(absl::StrCat("step ", history.step, " is negative"));
  }
  const bool empty_at_start = history.step == 0 && layout.count == 0;
  if (layout.count != static_cast<uint64_t>(h_flow_dim_) && !empty_at_start) {
    return BlobError(absl::StrCat("h_flow has ", layout.count,
                                  " floats at step ", history.step,
                                  ", expected ", h_flow_dim_));
  }
  history.h_flow.reserve(layout.count);
  const size_t floats_offset = layout.step_offset + 12;
  for (uint64_t i = 0; i < layout.count; ++i) {
    const float value = FloatFromBits(
        static_cast<uint32_t>(GetLittleEndian(blob, floats_offset + 4 * i, 4)));
    if (!std::isfinite(value)) {
      return BlobError(
          absl::StrCat("h_flow[", i, "] is not finite (", value, ")"));
    }
    history.h_flow.push_back(value);
  }
  return history;
}

uint64_t DefaultSeed(absl::string_view episode_id, int64_t step) {
  std::string material(episode_id);
  material.push_back('\0');
  absl::StrAppend(&material, step);
  return GetLittleEndian(Sha256Raw(material), 0, 8);
}

}  // namespace gcvla

#include "server/episode_state_codec.h"

#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/hmac.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "models/package/sha256.h"
#include "server/log_text.h"

namespace gcvla {
namespace {

constexpr char kMagic[4] = {'G', 'C', 'E', 'S'};
constexpr uint16_t kAuthSha256 = 0;
constexpr uint16_t kAuthHmacSha256 = 1;
constexpr size_t kTagBytes = 32;
// magic + version + auth + key id + fingerprint length.
constexpr size_t kHeaderBytes = 4 + 2 + 2 + 4 + 2;
// header + step + count + chunk count + tag.
constexpr size_t kMinBlobBytes = kHeaderBytes + 8 + 4 + 4 + kTagBytes;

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

absl::Status CannotContinue(absl::string_view message) {
  return absl::FailedPreconditionError(
      absl::StrCat("state.blob: ", message, "; start a new episode"));
}

// Where the parts of a blob lie, from its header alone.
struct BlobLayout {
  uint16_t auth = kAuthSha256;
  uint32_t key_id = 0;
  size_t fingerprint_bytes = 0;
  size_t step_offset = 0;
  uint64_t count = 0;         // h_flow floats, after the step and count
  uint64_t chunk_offset = 0;  // of the previous chunk's count
  uint64_t chunk_count = 0;
  uint64_t total_bytes = 0;  // including the tag
};

// Length, magic and version.
absl::Status CheckVersion(absl::string_view blob) {
  if (blob.size() < kMinBlobBytes) {
    return BlobError(absl::StrCat("too short: ", blob.size(),
                                  " bytes, an episode state has at least ",
                                  kMinBlobBytes));
  }
  if (std::memcmp(blob.data(), kMagic, sizeof(kMagic)) != 0) {
    return BlobError("bad magic: not an episode state written by gcvla-serve");
  }
  const uint64_t version = GetLittleEndian(blob, 4, 2);
  if (version == 1) {
    return CannotContinue(
        "episode state version 1 (unsigned, from an older gcvla-serve) is "
        "no longer read, this server reads version 3");
  }
  if (version == 2) {
    return CannotContinue(
        "episode state version 2 (from a gcvla-serve before real-time "
        "chunking: it does not carry the previous action chunk) is no longer "
        "read, this server reads version 3");
  }
  if (version != EpisodeStateCodec::kVersion) {
    return BlobError(absl::StrCat("unsupported episode state version ", version,
                                  " (this server reads version ",
                                  EpisodeStateCodec::kVersion, ")"));
  }
  return absl::OkStatus();
}

// Checks magic, version, auth kind and that the blob is exactly as long as
// its header says; fills `layout`.
absl::Status ReadLayout(absl::string_view blob, BlobLayout* layout) {
  if (absl::Status s = CheckVersion(blob); !s.ok()) return s;
  layout->auth = static_cast<uint16_t>(GetLittleEndian(blob, 6, 2));
  layout->key_id = static_cast<uint32_t>(GetLittleEndian(blob, 8, 4));
  if (layout->auth != kAuthSha256 && layout->auth != kAuthHmacSha256) {
    return BlobError(absl::StrCat("unknown auth kind ", layout->auth,
                                  " (0: sha256 checksum, 1: HMAC-SHA256)"));
  }
  if (layout->auth == kAuthSha256 && layout->key_id != 0) {
    return BlobError("an unsigned episode state must have key id 0");
  }
  layout->fingerprint_bytes = GetLittleEndian(blob, 12, 2);
  layout->step_offset = kHeaderBytes + layout->fingerprint_bytes;
  // The count field sits after the step; the header is too short for it
  // when the fingerprint length is bogus.
  if (blob.size() < layout->step_offset + 12 + kTagBytes) {
    return BlobError(absl::StrCat("truncated: ", blob.size(),
                                  " bytes, the fingerprint length alone needs ",
                                  layout->step_offset + 12 + kTagBytes));
  }
  layout->count = GetLittleEndian(blob, layout->step_offset + 8, 4);
  layout->chunk_offset = layout->step_offset + 12 + 4 * layout->count;
  if (blob.size() < layout->chunk_offset + 4 + kTagBytes) {
    return BlobError(absl::StrCat("truncated: ", blob.size(),
                                  " bytes, its header describes at least ",
                                  layout->chunk_offset + 4 + kTagBytes));
  }
  layout->chunk_count = GetLittleEndian(blob, layout->chunk_offset, 4);
  layout->total_bytes =
      layout->chunk_offset + 4 + 4 * layout->chunk_count + kTagBytes;
  if (blob.size() < layout->total_bytes) {
    return BlobError(absl::StrCat("truncated: ", blob.size(),
                                  " bytes, its header describes ",
                                  layout->total_bytes));
  }
  if (blob.size() > layout->total_bytes) {
    return BlobError(absl::StrCat(blob.size() - layout->total_bytes,
                                  " trailing bytes after the tag"));
  }
  return absl::OkStatus();
}

// The floats of `bytes` (little-endian float32 each) into `out`, each
// finite and within [-bound, bound]; `name` is the field in the message.
absl::Status ReadFloats(absl::string_view bytes, absl::string_view name,
                        float bound, std::vector<float>* out) {
  const size_t count = bytes.size() / 4;
  out->reserve(count);
  for (size_t i = 0; i < count; ++i) {
    const float value =
        FloatFromBits(static_cast<uint32_t>(GetLittleEndian(bytes, 4 * i, 4)));
    if (!std::isfinite(value)) {
      return BlobError(
          absl::StrCat(name, "[", i, "] is not finite (", value, ")"));
    }
    if (std::fabs(value) > bound) {
      return BlobError(absl::StrCat(name, "[", i, "] = ", value,
                                    " is outside [-", bound, ", ", bound, "]"));
    }
    out->push_back(value);
  }
  return absl::OkStatus();
}

// Step, h_flow and the previous chunk, range-checked whatever the tag said
// (a signing key may leak; a model may misbehave). Both float arrays are
// empty at step 0 and have their widths after it.
absl::StatusOr<FlowHistory> ReadHistory(const ParsedEpisodeState& state,
                                        int h_flow_dim,
                                        int previous_chunk_floats) {
  FlowHistory history;
  history.step = state.step();
  if (history.step < 0 || history.step >= EpisodeStateCodec::kMaxStep) {
    return BlobError(absl::StrCat("step ", history.step, " is outside [0, ",
                                  EpisodeStateCodec::kMaxStep, ")"));
  }
  const bool at_start = history.step == 0;
  const uint64_t count = state.h_flow_bytes().size() / 4;
  const uint64_t chunk_count = state.previous_chunk_bytes().size() / 4;
  if (count != static_cast<uint64_t>(h_flow_dim) && !(at_start && count == 0)) {
    return BlobError(absl::StrCat("h_flow has ", count, " floats at step ",
                                  history.step, ", expected ", h_flow_dim));
  }
  if (chunk_count != static_cast<uint64_t>(previous_chunk_floats) &&
      !(at_start && chunk_count == 0)) {
    return BlobError(absl::StrCat("previous_chunk has ", chunk_count,
                                  " floats at step ", history.step,
                                  ", expected ", previous_chunk_floats));
  }
  if (absl::Status s =
          ReadFloats(state.h_flow_bytes(), "h_flow",
                     EpisodeStateCodec::kMaxAbsHFlow, &history.h_flow);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = ReadFloats(
          state.previous_chunk_bytes(), "previous_chunk",
          EpisodeStateCodec::kMaxAbsPreviousChunk, &history.previous_chunk);
      !s.ok()) {
    return s;
  }
  return history;
}

// Release/acquire: a thread that sees the counts a test installed sees them
// constructed.
std::atomic<EpisodeStateCodec::ReadCounts*> read_counts{nullptr};

void Count(std::atomic<int64_t> EpisodeStateCodec::ReadCounts::*counter) {
  EpisodeStateCodec::ReadCounts* counts =
      read_counts.load(std::memory_order_acquire);
  if (counts != nullptr) {
    (counts->*counter).fetch_add(1, std::memory_order_relaxed);
  }
}

}  // namespace

EpisodeStateCodec::EpisodeStateCodec(std::string model_fingerprint,
                                     int h_flow_dim, EpisodeStateKeys keys,
                                     int previous_chunk_floats)
    : model_fingerprint_(std::move(model_fingerprint)),
      h_flow_dim_(h_flow_dim),
      previous_chunk_floats_(previous_chunk_floats),
      keys_(std::move(keys)) {}

std::string EpisodeStateCodec::Tag(const EpisodeStateKeys::Key* key,
                                   absl::string_view episode_id,
                                   absl::string_view signed_bytes) {
  std::string bound;
  PutLittleEndian(episode_id.size(), 4, &bound);
  absl::StrAppend(&bound, episode_id, signed_bytes);
  if (key == nullptr) return Sha256Raw(bound);
  unsigned char mac[EVP_MAX_MD_SIZE];
  unsigned int mac_bytes = 0;
  HMAC(EVP_sha256(), key->secret.data(), static_cast<int>(key->secret.size()),
       reinterpret_cast<const unsigned char*>(bound.data()), bound.size(), mac,
       &mac_bytes);
  return std::string(reinterpret_cast<const char*>(mac), mac_bytes);
}

std::string EpisodeStateCodec::Encode(const FlowHistory& history,
                                      absl::string_view episode_id) const {
  const EpisodeStateKeys::Key* key =
      keys_.empty() ? nullptr : &keys_.signing_key();
  std::string blob(kMagic, sizeof(kMagic));
  PutLittleEndian(kVersion, 2, &blob);
  PutLittleEndian(key == nullptr ? kAuthSha256 : kAuthHmacSha256, 2, &blob);
  PutLittleEndian(key == nullptr ? 0 : key->id, 4, &blob);
  // Fingerprints are "sha256:" + 64 hex characters, far below the u16 limit.
  PutLittleEndian(model_fingerprint_.size(), 2, &blob);
  blob.append(model_fingerprint_);
  PutLittleEndian(static_cast<uint64_t>(history.step), 8, &blob);
  for (const std::vector<float>* values :
       {&history.h_flow, &history.previous_chunk}) {
    PutLittleEndian(values->size(), 4, &blob);
    for (float value : *values) {
      PutLittleEndian(BitsFromFloat(value), 4, &blob);
    }
  }
  blob.append(Tag(key, episode_id, blob));
  return blob;
}

absl::Status EpisodeStateCodec::VerifyTag(const ParsedEpisodeState& state,
                                          absl::string_view episode_id) const {
  const uint16_t auth = state.auth();
  const uint32_t key_id = state.key_id();
  const EpisodeStateKeys::Key* key = nullptr;
  if (keys_.empty() && auth == kAuthHmacSha256) {
    return CannotContinue(
        absl::StrCat("episode state is signed (key id ", KeyIdHex(key_id),
                     ") and this server has no --state_key_file to verify it"));
  }
  if (!keys_.empty()) {
    if (auth != kAuthHmacSha256) {
      return CannotContinue(
          "episode state is not signed and this server accepts only signed "
          "states (--state_key_file)");
    }
    key = keys_.Find(key_id);
    if (key == nullptr) {
      return CannotContinue(absl::StrCat("episode state is signed with key id ",
                                         KeyIdHex(key_id),
                                         ", which this server does not hold"));
    }
  }
  Count(&ReadCounts::tag_checks);
  const std::string expected = Tag(key, episode_id, state.signed_bytes());
  if (CRYPTO_memcmp(expected.data(), state.tag().data(), kTagBytes) == 0) {
    return absl::OkStatus();
  }
  return BlobError(absl::StrCat(
      key != nullptr ? "signature does not verify" : "checksum mismatch",
      ": the episode state was edited, forged, corrupted or issued for "
      "another episode_id; send next_state back unchanged, with the "
      "episode_id it was issued for"));
}

ParsedEpisodeState EpisodeStateCodec::Parse(absl::string_view blob) {
  Count(&ReadCounts::parses);
  ParsedEpisodeState state;
  state.blob_ = blob;
  if (blob.empty()) return state;
  BlobLayout layout;
  state.status_ = ReadLayout(blob, &layout);
  if (!state.status_.ok()) return state;
  state.version_ = kVersion;
  state.auth_ = layout.auth;
  state.key_id_ = layout.key_id;
  state.fingerprint_ = blob.substr(kHeaderBytes, layout.fingerprint_bytes);
  state.signed_bytes_ = blob.substr(0, blob.size() - kTagBytes);
  state.tag_ = blob.substr(blob.size() - kTagBytes);
  state.step_ =
      static_cast<int64_t>(GetLittleEndian(blob, layout.step_offset, 8));
  state.h_flow_bytes_ = blob.substr(layout.step_offset + 12, 4 * layout.count);
  state.previous_chunk_bytes_ =
      blob.substr(layout.chunk_offset + 4, 4 * layout.chunk_count);
  return state;
}

void EpisodeStateCodec::SetReadCountsForTest(ReadCounts* counts) {
  read_counts.store(counts, std::memory_order_release);
}

absl::StatusOr<EpisodeStateCodec::VerifiedState> EpisodeStateCodec::Verify(
    const ParsedEpisodeState& state, absl::string_view episode_id) const {
  if (!state.status().ok()) return state.status();
  if (!state.empty()) {
    if (absl::Status s = VerifyTag(state, episode_id); !s.ok()) return s;
  }
  return VerifiedState(this, state);
}

absl::StatusOr<FlowHistory> EpisodeStateCodec::Decode(
    const VerifiedState& verified) const {
  if (verified.verifier_ != this) {
    return absl::InternalError(
        "state.blob: decoded by a codec other than the one that verified it");
  }
  const ParsedEpisodeState& state = verified.parsed();
  if (state.empty()) return FlowHistory{};
  if (state.fingerprint() != model_fingerprint_) {
    return CannotContinue(
        absl::StrCat("episode state is from model ",
                     ForLog(state.fingerprint(), kMaxLoggedIdBytes),
                     ", this server runs ", model_fingerprint_));
  }
  return ReadHistory(state, h_flow_dim_, previous_chunk_floats_);
}

absl::StatusOr<FlowHistory> EpisodeStateCodec::Decode(
    absl::string_view blob, absl::string_view episode_id) const {
  absl::StatusOr<VerifiedState> verified = Verify(Parse(blob), episode_id);
  if (!verified.ok()) return verified.status();
  return Decode(*verified);
}

std::string EpisodeStateCodec::Description() const {
  if (keys_.empty()) {
    return "episode states are integrity-checked only (sha256), not "
           "authenticated: a client can edit its own state within the "
           "range checks; --state_key_file=FILE signs them with HMAC-SHA256 "
           "(docs/SECURITY.md)";
  }
  std::string ids;
  for (const EpisodeStateKeys::Key& key : keys_.keys()) {
    absl::StrAppend(&ids, ids.empty() ? "" : ", ", KeyIdHex(key.id));
  }
  return absl::StrCat(
      "episode states are signed with HMAC-SHA256 key id ",
      KeyIdHex(keys_.signing_key().id), "; ", keys_.keys().size(),
      keys_.keys().size() == 1 ? " key verifies (" : " keys verify (", ids,
      ")");
}

uint64_t DefaultSeed(absl::string_view episode_id, int64_t step) {
  std::string material(episode_id);
  material.push_back('\0');
  absl::StrAppend(&material, step);
  return GetLittleEndian(Sha256Raw(material), 0, 8);
}

}  // namespace gcvla

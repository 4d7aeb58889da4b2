// EpisodeStateKeys: the HMAC-SHA256 keys that sign and verify EpisodeState
// blobs, read once from --state_key_file at start-up. The first key signs,
// every key verifies, so a key is rotated in without ending episodes (see
// docs/SECURITY.md). Each key is known by its key id, the first 4 bytes of
// sha256(key), which a blob carries so that verification picks its key. An
// empty set means "integrity-checked only". Immutable after Parse(); safe
// from any thread.
#ifndef GCVLA_SERVER_EPISODE_STATE_KEYS_H_
#define GCVLA_SERVER_EPISODE_STATE_KEYS_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

class EpisodeStateKeys {
 public:
  // Shortest key accepted, in bytes (64 hex characters):
  // `openssl rand -hex 32` writes one.
  static constexpr size_t kMinKeyBytes = 32;

  struct Key {
    uint32_t id = 0;     // first 4 bytes of sha256(secret), little-endian
    std::string secret;  // raw bytes
  };

  // No keys: states are integrity-checked only.
  EpisodeStateKeys() = default;

  // `text` is a key file: one hex key per line (at least kMinKeyBytes bytes;
  // surrounding spaces ignored), blank lines and lines starting with '#'
  // skipped. INVALID_ARGUMENT "<source>:<line>: ..." for the first bad line
  // (never quoting the key), a repeated key or key id, and a file with no
  // key.
  static absl::StatusOr<EpisodeStateKeys> Parse(absl::string_view text,
                                                absl::string_view source);
  // Parse() on the file at `path`. NOT_FOUND when it cannot be read;
  // PERMISSION_DENIED when every user may read it (the keys forge states).
  static absl::StatusOr<EpisodeStateKeys> ReadFile(const std::string& path);

  bool empty() const { return keys_.empty(); }
  // The signing key; only when !empty().
  const Key& signing_key() const { return keys_.front(); }
  // The key with `id`, or nullptr.
  const Key* Find(uint32_t id) const;
  const std::vector<Key>& keys() const { return keys_; }

 private:
  std::vector<Key> keys_;
};

// "1a2b3c4d": a key id as 8 hex characters, as logs and errors print it.
std::string KeyIdHex(uint32_t id);

}  // namespace gcvla

#endif  // GCVLA_SERVER_EPISODE_STATE_KEYS_H_

#include "server/episode_state_keys.h"

#include <sys/stat.h>

#include <utility>

#include "absl/status/status.h"
#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "models/package/sha256.h"
#include "server/read_file.h"

namespace gcvla {
namespace {

uint32_t KeyIdOf(absl::string_view secret) {
  const std::string digest = absl::HexStringToBytes(Sha256Hex(secret));
  uint32_t id = 0;
  for (int i = 0; i < 4; ++i) {
    id |= uint32_t{static_cast<unsigned char>(digest[i])} << (8 * i);
  }
  return id;
}

// The raw key of one non-comment line, or why it is not one. Never quotes
// the line: it is a secret.
absl::StatusOr<std::string> ParseKeyLine(absl::string_view line) {
  for (size_t i = 0; i < line.size(); ++i) {
    if (!absl::ascii_isxdigit(static_cast<unsigned char>(line[i]))) {
      return absl::InvalidArgumentError(
          absl::StrCat("character ", i + 1,
                       " is not a hex digit (one hex key per line, e.g. from "
                       "`openssl rand -hex 32`)"));
    }
  }
  if (line.size() % 2 != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("odd number of hex digits (", line.size(), ")"));
  }
  if (line.size() / 2 < EpisodeStateKeys::kMinKeyBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat("key has ", line.size() / 2, " bytes, at least ",
                     EpisodeStateKeys::kMinKeyBytes, " are required (",
                     2 * EpisodeStateKeys::kMinKeyBytes, " hex digits)"));
  }
  return absl::HexStringToBytes(line);
}

}  // namespace

std::string KeyIdHex(uint32_t id) {
  return absl::StrFormat("%02x%02x%02x%02x", id & 0xff, (id >> 8) & 0xff,
                         (id >> 16) & 0xff, (id >> 24) & 0xff);
}

absl::StatusOr<EpisodeStateKeys> EpisodeStateKeys::Parse(
    absl::string_view text, absl::string_view source) {
  EpisodeStateKeys out;
  int line_number = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++line_number;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || line.front() == '#') continue;
    auto refuse = [&](absl::string_view why) {
      return absl::InvalidArgumentError(
          absl::StrCat(source, ":", line_number, ": ", why));
    };
    absl::StatusOr<std::string> secret = ParseKeyLine(line);
    if (!secret.ok()) return refuse(secret.status().message());
    Key key{KeyIdOf(*secret), *std::move(secret)};
    for (const Key& earlier : out.keys_) {
      if (earlier.secret == key.secret) return refuse("repeats an earlier key");
      if (earlier.id == key.id) {
        return refuse(absl::StrCat("key id ", KeyIdHex(key.id),
                                   " repeats an earlier key's id"));
      }
    }
    out.keys_.push_back(std::move(key));
  }
  if (out.keys_.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(source, ": no key (one hex key per line)"));
  }
  return out;
}

absl::StatusOr<EpisodeStateKeys> EpisodeStateKeys::ReadFile(
    const std::string& path) {
  absl::StatusOr<std::string> text =
      ReadSecretFile(path, "keys that sign episode states");
  if (!text.ok()) return text.status();
  return Parse(*text, path);
}

const EpisodeStateKeys::Key* EpisodeStateKeys::Find(uint32_t id) const {
  for (const Key& key : keys_) {
    if (key.id == id) return &key;
  }
  return nullptr;
}

}  // namespace gcvla

// ReadMsgpack: the strict msgpack reader of the openpi front door. Checks
// one whole message (no trailing bytes) against MsgpackLimits (nesting
// depth, map entries, list length, str bytes, bin bytes; ext types refused)
// on its bytes, before anything is allocated for them, naming where a limit
// is broken ("observation: images/cam_high: ..."), then parses it with
// libmsgpack-cxx under the same limits. str and bin values reference the
// message bytes (no copy), so the bytes must outlive the returned handle. Also
// the lookups the decoders share: map keys may be str or bin (openpi's NumPy
// packer sends bin keys). Stateless; safe from any thread.
#ifndef GCVLA_SERVER_OPENPI_MSGPACK_READER_H_
#define GCVLA_SERVER_OPENPI_MSGPACK_READER_H_

#ifndef MSGPACK_NO_BOOST
#define MSGPACK_NO_BOOST
#endif
#include <cstddef>
#include <msgpack.hpp>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla::openpi {

struct MsgpackLimits {
  // Containers nested in containers: the top-level map is depth 1.
  int max_depth = 8;
  int max_map_entries = 256;
  int max_list_length = 4096;
  int max_str_bytes = 64 << 10;
  // One bin value (an image's pixels): the message bound covers it too.
  int64_t max_bin_bytes = int64_t{16} << 20;
};

// INVALID_ARGUMENT "<what>: <path>: ..." naming the limit or the malformed
// part and, where there is one, its path: map keys from the top joined by
// "/" (escaped, cut to 64 bytes), list indices as "[i]".
absl::StatusOr<msgpack::object_handle> ReadMsgpack(
    absl::string_view bytes, const MsgpackLimits& limits,
    absl::string_view what = "message");

// The value of `key` in `map` (a MAP object; keys str or bin); null when
// absent or when `map` is not a map.
const msgpack::object* FindKey(const msgpack::object& map,
                               absl::string_view key);
// The bytes of a str or bin object; nullopt for other types.
std::optional<absl::string_view> BytesOf(const msgpack::object& object);
// "map", "str", "bin", "float", ... for error messages.
const char* TypeName(const msgpack::object& object);

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_MSGPACK_READER_H_

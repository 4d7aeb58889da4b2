// ForLog: a client-supplied (or client-influenced) string made safe to
// embed in one log line or one error text: at most `max_bytes` of it,
// non-printable bytes, quotes and backslashes C-escaped, and, when it was
// cut, a visible marker with the number of bytes left out. So no client can
// grow a log line, split it, or forge another. Stateless; any thread.
#ifndef GCVLA_SERVER_LOG_TEXT_H_
#define GCVLA_SERVER_LOG_TEXT_H_

#include <cstddef>
#include <string>

#include "absl/strings/string_view.h"

namespace gcvla {

// Bounds for ids (episode ids, fingerprints) and for whole status messages,
// in input bytes; the escaped text is at most 4x as long plus the marker.
inline constexpr size_t kMaxLoggedIdBytes = 128;
inline constexpr size_t kMaxLoggedMessageBytes = 256;

// "abc\x01" for "abc\1"; "aaaa...[+1048448 bytes]" for a cut text.
std::string ForLog(absl::string_view text, size_t max_bytes);

}  // namespace gcvla

#endif  // GCVLA_SERVER_LOG_TEXT_H_

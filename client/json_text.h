#ifndef GCVLA_CLIENT_JSON_TEXT_H_
#define GCVLA_CLIENT_JSON_TEXT_H_

// Compact JSON text whose numbers are in shortest round-trip form. nlohmann's
// dump() prints doubles with Grisu2, which round-trips but is not always
// shortest: the double nearest 0.005850685 dumps as 0.0058506849999999996.
// This writes every double with std::to_chars (shortest, exact), so a float
// stored as the double of its shortest form (response_json.h) prints as that
// form. Stateless; safe from any thread.

#include <nlohmann/json.hpp>
#include <string>

namespace gcvla::client {

// Same text as value.dump() (no spaces, keys in the object's order, invalid
// UTF-8 replaced by U+FFFD) except that doubles are shortest; NaN and
// infinities print as null, as in dump().
std::string JsonText(const nlohmann::json& value);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_JSON_TEXT_H_

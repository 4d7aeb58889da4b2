// SHA-256 digests (OpenSSL EVP) as lowercase hex, for package manifests and
// the model fingerprint. Stateless free functions; safe from any thread.
#ifndef GCVLA_MODELS_PACKAGE_SHA256_H_
#define GCVLA_MODELS_PACKAGE_SHA256_H_

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

// 64 lowercase hex characters.
std::string Sha256Hex(absl::string_view bytes);

// Streams the file in chunks, so a multi-GB weights file is never held
// whole. NOT_FOUND if it cannot be opened, DATA_LOSS on a read error.
absl::StatusOr<std::string> Sha256FileHex(const std::string& path);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_SHA256_H_

// CheckJsonDepth: refuses JSON text nested deeper than a bound before any
// document is built from it. nlohmann's DOM copies, compares and prints
// recursively, so a value nested a million deep overflows the stack of the
// thread that touches it; this pass is nlohmann's own SAX parser (an
// explicit stack, no recursion) counting depth and building nothing.
// Stateless; any thread.
#ifndef GCVLA_MODELS_PACKAGE_JSON_DEPTH_H_
#define GCVLA_MODELS_PACKAGE_JSON_DEPTH_H_

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace gcvla {

// Deep enough for every file of a package (config.json nests 3 levels, a
// safetensors header 3) and far too shallow to hurt any stack.
inline constexpr int kMaxPackageJsonDepth = 32;

// INVALID_ARGUMENT "<label>: nested deeper than <max_depth> levels" when an
// object or array opens at depth max_depth + 1. Text that is not JSON
// passes (the parser that follows refuses it with its own message).
absl::Status CheckJsonDepth(absl::string_view text, int max_depth,
                            absl::string_view label);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_JSON_DEPTH_H_

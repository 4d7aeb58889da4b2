// Shared by the libFuzzer targets of tests/fuzz: the shipped tiny config and
// FUZZ_CHECK, the oracle that turns a broken contract into a crash libFuzzer
// reports (and keeps the input of).
#ifndef GCVLA_TESTS_FUZZ_FUZZ_UTIL_H_
#define GCVLA_TESTS_FUZZ_FUZZ_UTIL_H_

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "models/model_config.h"

#define FUZZ_CHECK(condition, ...)                                     \
  do {                                                                 \
    if (!(condition)) {                                                \
      std::fprintf(stderr, "%s:%d: FUZZ_CHECK(%s) failed: ", __FILE__, \
                   __LINE__, #condition);                              \
      std::fprintf(stderr, __VA_ARGS__);                               \
      std::fprintf(stderr, "\n");                                      \
      std::abort();                                                    \
    }                                                                  \
  } while (0)

namespace gcvla::fuzz {

inline std::string ReadSourceFile(const std::string& relative_path) {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/" + relative_path);
  FUZZ_CHECK(in.good(), "cannot read %s", relative_path.c_str());
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

inline const ModelConfig& TinyConfig() {
  static const ModelConfig* config = [] {
    absl::StatusOr<ModelConfig> parsed =
        ModelConfig::FromJson(ReadSourceFile("models/configs/tiny.json"));
    FUZZ_CHECK(parsed.ok(), "%s", parsed.status().ToString().c_str());
    return new ModelConfig(*std::move(parsed));
  }();
  return *config;
}

// The previous chunk an EpisodeState of the tiny model carries: H_A x the
// physical dims.
inline int PreviousChunkFloats() {
  return TinyConfig().action_horizon *
         static_cast<int>(TinyConfig().physical_dims.size());
}

// A refusal must be INVALID_ARGUMENT (or `also`, when given) and its message
// must start with `field`: never INTERNAL, never a bare message.
inline void CheckRefusal(const absl::Status& status, const char* field,
                         absl::StatusCode also = absl::StatusCode::kOk) {
  FUZZ_CHECK(status.code() == absl::StatusCode::kInvalidArgument ||
                 (also != absl::StatusCode::kOk && status.code() == also),
             "unexpected code: %s", status.ToString().c_str());
  FUZZ_CHECK(absl::StartsWith(status.message(), field),
             "message does not start with '%s': %s", field,
             status.ToString().c_str());
}

}  // namespace gcvla::fuzz

#endif  // GCVLA_TESTS_FUZZ_FUZZ_UTIL_H_

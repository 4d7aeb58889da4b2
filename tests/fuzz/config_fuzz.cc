// config.json text -> ModelConfig::FromJson. Accepted configs round-trip:
// FromJson(ToJson(c)) == c and ToJson is stable.
#include <cstddef>
#include <cstdint>
#include <string>

#include "models/model_config.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  const absl::StatusOr<gcvla::ModelConfig> config =
      gcvla::ModelConfig::FromJson(text);
  if (!config.ok()) {
    gcvla::fuzz::CheckRefusal(config.status(), "config.json: ");
    return 0;
  }
  const std::string json = config->ToJson();
  const absl::StatusOr<gcvla::ModelConfig> again =
      gcvla::ModelConfig::FromJson(json);
  FUZZ_CHECK(again.ok(), "ToJson() output refused: %s",
             again.status().ToString().c_str());
  FUZZ_CHECK(*again == *config, "FromJson(ToJson(c)) != c");
  FUZZ_CHECK(again->ToJson() == json, "ToJson() not stable");
  return 0;
}

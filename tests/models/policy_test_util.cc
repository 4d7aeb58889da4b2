#include "tests/models/policy_test_util.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "models/model_weights.h"

namespace gcvla::testing_util {

const ModelConfig& TinyConfig() {
  static const ModelConfig* config = [] {
    std::ifstream in(std::string(GCVLA_SOURCE_DIR) +
                     "/models/configs/tiny.json");
    std::stringstream ss;
    ss << in.rdbuf();
    absl::StatusOr<ModelConfig> parsed = ModelConfig::FromJson(ss.str());
    if (!parsed.ok()) {
      std::fprintf(stderr, "tiny.json: %s\n",
                   parsed.status().ToString().c_str());
      std::abort();
    }
    return new ModelConfig(*parsed);
  }();
  return *config;
}

const std::string& TinyPackageDir() {
  static const std::string* dir = [] {
    auto* path = new std::string(::testing::TempDir() + "/gcvla_tiny_package_" +
                                 std::to_string(::getpid()));
    absl::Status s = InitPackage(TinyConfig(), /*seed=*/0, *path);
    if (!s.ok()) {
      std::fprintf(stderr, "InitPackage: %s\n", s.ToString().c_str());
      std::abort();
    }
    return path;
  }();
  return *dir;
}

float MaxAbsDiff(const std::vector<float>& a, const std::vector<float>& b) {
  if (a.size() != b.size()) return INFINITY;
  float diff = 0.f;
  for (size_t i = 0; i < a.size(); ++i)
    diff = std::max(diff, std::abs(a[i] - b[i]));
  return diff;
}

}  // namespace gcvla::testing_util

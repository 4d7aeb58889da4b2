// Shared fixtures for the model tests: the tiny config, a tiny package
// generated once per test binary, and small comparison helpers.
#ifndef GCVLA_TESTS_MODELS_POLICY_TEST_UTIL_H_
#define GCVLA_TESTS_MODELS_POLICY_TEST_UTIL_H_

#include <string>
#include <vector>

#include "models/model_config.h"

namespace gcvla::testing_util {

// models/configs/tiny.json, parsed (aborts the test binary if it fails).
const ModelConfig& TinyConfig();
// A tiny package (seed 0) written once under the test temp dir.
const std::string& TinyPackageDir();

float MaxAbsDiff(const std::vector<float>& a, const std::vector<float>& b);

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_MODELS_POLICY_TEST_UTIL_H_

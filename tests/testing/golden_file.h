// The golden rule files (tests/golden/): cases with their outcomes that the
// C++ and the Python suites both read, so that the two implementations of
// one rule cannot drift apart. A test target that includes this defines
// GCVLA_SOURCE_DIR (the checkout) and links nlohmann_json.
#ifndef GCVLA_TESTS_TESTING_GOLDEN_FILE_H_
#define GCVLA_TESTS_TESTING_GOLDEN_FILE_H_

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "gtest/gtest.h"

namespace gcvla::testing_util {

// tests/golden/<name>.
inline std::string GoldenPath(const std::string& name) {
  return std::string(GCVLA_SOURCE_DIR) + "/tests/golden/" + name;
}

// The file's bytes; a missing file fails the test that asked.
inline std::string ReadGoldenText(const std::string& name) {
  std::ifstream in(GoldenPath(name), std::ios::binary);
  EXPECT_TRUE(in.good()) << "cannot read " << GoldenPath(name);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

inline nlohmann::json ReadGolden(const std::string& name) {
  return nlohmann::json::parse(ReadGoldenText(name));
}

// The lines of a golden JSON-lines file, without their '\n'.
inline std::vector<std::string> ReadGoldenLines(const std::string& name) {
  std::vector<std::string> lines;
  std::istringstream in(ReadGoldenText(name));
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_GOLDEN_FILE_H_

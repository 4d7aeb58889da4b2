// ParseAddress and IsLoopbackTarget against tests/golden/address_parsing.json,
// the cases the Python client is held to as well
// (tests/python/test_golden_client_rules.py).
#include "client/channel_target.h"

#include <nlohmann/json.hpp>
#include <string>

#include "absl/status/status.h"
#include "gtest/gtest.h"
#include "tests/testing/golden_file.h"

namespace gcvla::client {
namespace {

const nlohmann::json& Golden() {
  static const nlohmann::json* golden =
      new nlohmann::json(testing_util::ReadGolden("address_parsing.json"));
  return *golden;
}

TEST(ParseAddressTest, EachAddressParsesAsTheGoldenFileSays) {
  ASSERT_FALSE(Golden().at("parse").empty());
  for (const nlohmann::json& c : Golden().at("parse")) {
    const std::string address = c.at("address").get<std::string>();
    SCOPED_TRACE("address \"" + address + "\"");
    absl::StatusOr<ChannelTarget> target = ParseAddress(address);
    // EXPECT, not ASSERT: one disagreement must not hide the next.
    if (c.contains("error")) {
      if (target.ok()) {
        ADD_FAILURE() << "accepted as " << target->target;
        continue;
      }
      EXPECT_EQ(target.status().code(), absl::StatusCode::kInvalidArgument);
      EXPECT_EQ(target.status().message(), c.at("error").get<std::string>());
      continue;
    }
    if (!target.ok()) {
      ADD_FAILURE() << target.status();
      continue;
    }
    EXPECT_EQ(target->target, c.at("target").get<std::string>());
    EXPECT_EQ(target->balanced, c.at("balanced").get<bool>());
  }
}

TEST(IsLoopbackTargetTest, EachTargetIsLoopbackAsTheGoldenFileSays) {
  ASSERT_FALSE(Golden().at("loopback").empty());
  for (const nlohmann::json& c : Golden().at("loopback")) {
    const std::string target = c.at("target").get<std::string>();
    EXPECT_EQ(IsLoopbackTarget(target), c.at("loopback").get<bool>())
        << "target \"" << target << "\"";
  }
}

}  // namespace
}  // namespace gcvla::client

#include "client/channel_target.h"

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

using ::testing::HasSubstr;

ChannelTarget Parsed(absl::string_view address) {
  absl::StatusOr<ChannelTarget> target = ParseAddress(address);
  EXPECT_TRUE(target.ok()) << address << ": " << target.status();
  return target.value_or(ChannelTarget{});
}

TEST(ParseAddressTest, OneHostPortGoesAsIsUnbalanced) {
  for (const char* address :
       {"127.0.0.1:50051", "localhost:50051", "policy.lab:50051", "[::1]:1"}) {
    const ChannelTarget t = Parsed(address);
    EXPECT_EQ(t.target, address);
    EXPECT_FALSE(t.balanced) << address;
  }
}

TEST(ParseAddressTest, SchemesGoAsIsAndDnsOrSeveralAddressesAreBalanced) {
  EXPECT_TRUE(Parsed("dns:///gcvla-headless:50051").balanced);
  EXPECT_TRUE(Parsed("dns://10.0.0.10/gcvla:50051").balanced);
  EXPECT_TRUE(Parsed("ipv4:127.0.0.1:1,127.0.0.1:2").balanced);
  EXPECT_FALSE(Parsed("ipv4:127.0.0.1:1").balanced);
  EXPECT_FALSE(Parsed("unix:/run/gcvla.sock").balanced);
  EXPECT_EQ(Parsed("dns:///gcvla-headless:50051").target,
            "dns:///gcvla-headless:50051");
}

TEST(ParseAddressTest, AListBecomesOneBalancedIpTarget) {
  ChannelTarget t = Parsed("127.0.0.1:1, localhost:2,10.1.2.3:3");
  EXPECT_EQ(t.target, "ipv4:127.0.0.1:1,127.0.0.1:2,10.1.2.3:3");
  EXPECT_TRUE(t.balanced);
  t = Parsed("[::1]:1,[fe80::1]:2");
  EXPECT_EQ(t.target, "ipv6:[::1]:1,[fe80::1]:2");
  EXPECT_TRUE(t.balanced);
}

TEST(ParseAddressTest, BadListEntriesAreNamed) {
  struct Case {
    const char* address;
    const char* message;
  };
  for (const Case& c : {
           Case{"", "address must not be empty"},
           Case{"127.0.0.1:1,", "empty entry"},
           Case{"127.0.0.1:1,127.0.0.1", "\"127.0.0.1\": expected host:port"},
           Case{"127.0.0.1:1,127.0.0.1:0", "\"127.0.0.1:0\": the port"},
           Case{"127.0.0.1:1,127.0.0.1:x", "\"127.0.0.1:x\": the port"},
           Case{"127.0.0.1:1,policy-b:2", "use dns:///policy-b:2"},
           Case{"127.0.0.1:1,[::1]:2", "\"[::1]:2\": a list is all IPv4"},
           Case{"127.0.0.1:1,[nonsense]:2", "\"[nonsense]:2\": a list takes"},
       }) {
    absl::StatusOr<ChannelTarget> target = ParseAddress(c.address);
    ASSERT_FALSE(target.ok()) << c.address;
    EXPECT_EQ(target.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(target.status().message(), HasSubstr(c.message)) << c.address;
  }
}

TEST(IsLoopbackTargetTest, EveryAddressMustBeLoopback) {
  for (const char* target :
       {"127.0.0.1:1", "localhost:1", "[::1]:1", "dns:///localhost:1",
        "ipv4:127.0.0.1:1,127.0.0.2:2", "ipv6:[::1]:1,[::1]:2", "localhost"}) {
    EXPECT_TRUE(IsLoopbackTarget(target)) << target;
  }
  for (const char* target :
       {"10.0.0.1:1", "policy.lab:1", "dns:///policy.lab:1",
        "ipv4:127.0.0.1:1,10.0.0.1:2", "ipv6:[::1]:1,[fe80::1]:2",
        "unix:/run/gcvla.sock", "dns:///", ""}) {
    EXPECT_FALSE(IsLoopbackTarget(target)) << target;
  }
}

}  // namespace
}  // namespace gcvla::client

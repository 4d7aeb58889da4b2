// Tests for ForLog: client text cut to a bound and escaped for one line.
#include "server/log_text.h"

#include <string>

#include "gtest/gtest.h"

namespace gcvla {
namespace {

TEST(ForLogTest, ShortTextIsEscapedWhole) {
  EXPECT_EQ(ForLog("ep-1", kMaxLoggedIdBytes), "ep-1");
  EXPECT_EQ(ForLog(std::string("a\"b\\c\nd\x01\xff", 9), kMaxLoggedIdBytes),
            "a\\\"b\\\\c\\nd\\x01\\xff");
}

TEST(ForLogTest, MebibyteIdIsCutTo128BytesWithMarker) {
  const std::string id(1 << 20, 'a');
  EXPECT_EQ(ForLog(id, kMaxLoggedIdBytes),
            std::string(128, 'a') + "...[+1048448 bytes]");
}

TEST(ForLogTest, EscapedCutTextIsAtMostFourTimesTheBound) {
  std::string expected;
  for (int i = 0; i < 128; ++i) expected += "\\x01";
  EXPECT_EQ(ForLog(std::string(4096, '\x01'), kMaxLoggedIdBytes),
            expected + "...[+3968 bytes]");
  EXPECT_EQ(ForLog(std::string(300, '\n'), kMaxLoggedIdBytes).find('\n'),
            std::string::npos);
}

TEST(ForLogTest, TextAtTheBoundIsNotMarked) {
  EXPECT_EQ(ForLog(std::string(128, 'x'), kMaxLoggedIdBytes),
            std::string(128, 'x'));
}

}  // namespace
}  // namespace gcvla

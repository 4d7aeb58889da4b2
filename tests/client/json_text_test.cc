#include "client/json_text.h"

#include <limits>

#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

using nlohmann::json;

TEST(JsonTextTest, DoubleOfAFloatsShortestFormPrintsThatForm) {
  // nlohmann's Grisu2 dump() gives 0.0058506849999999996 for this double.
  EXPECT_EQ(JsonText(json(0.005850685)), "0.005850685");
  EXPECT_EQ(JsonText(json(0.1)), "0.1");
  EXPECT_EQ(JsonText(json(-0.25)), "-0.25");
  EXPECT_EQ(JsonText(json(1.5e-7)), "1.5e-07");
}

TEST(JsonTextTest, IntegralDoublesKeepTheirFloatType) {
  EXPECT_EQ(JsonText(json(1.0)), "1.0");
  EXPECT_EQ(JsonText(json(-3.0)), "-3.0");
  EXPECT_EQ(JsonText(json(1e21)), "1e+21");
}

TEST(JsonTextTest, NonFiniteDoublesPrintAsNull) {
  EXPECT_EQ(JsonText(json(std::numeric_limits<double>::infinity())), "null");
  EXPECT_EQ(JsonText(json(std::numeric_limits<double>::quiet_NaN())), "null");
}

TEST(JsonTextTest, OtherValuesPrintAsDumpDoes) {
  const json value = json::parse(
      R"({"b": [1, -2, true, null, "q\"x"], "a": {"n": 18446744073709551615}})");

  EXPECT_EQ(JsonText(value), value.dump());
  EXPECT_EQ(JsonText(value),
            R"({"a":{"n":18446744073709551615},"b":[1,-2,true,null,"q\"x"]})");
}

TEST(JsonTextTest, InvalidUtf8IsReplacedNotThrown) {
  EXPECT_EQ(JsonText(json(std::string("a\xff"))), "\"a\xEF\xBF\xBD\"");
}

}  // namespace
}  // namespace gcvla::client

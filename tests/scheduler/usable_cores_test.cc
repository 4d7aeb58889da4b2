#include "scheduler/usable_cores.h"

#include "gtest/gtest.h"

namespace gcvla {
namespace {

TEST(UsableCoresTest, AffinityAloneWhenThereIsNoQuota) {
  EXPECT_EQ(UsableCoresFrom(6, "max 100000", std::nullopt, std::nullopt), 6);
  EXPECT_EQ(UsableCoresFrom(6, std::nullopt, "-1", "100000"), 6);
  EXPECT_EQ(UsableCoresFrom(3, std::nullopt, std::nullopt, std::nullopt), 3);
}

TEST(UsableCoresTest, CgroupQuotaCapsTheAffinityRoundingUp) {
  EXPECT_EQ(UsableCoresFrom(8, "200000 100000", std::nullopt, std::nullopt), 2);
  EXPECT_EQ(UsableCoresFrom(8, "150000 100000\n", std::nullopt, std::nullopt),
            2);
  EXPECT_EQ(UsableCoresFrom(8, "50000 100000", std::nullopt, std::nullopt), 1);
  EXPECT_EQ(UsableCoresFrom(8, std::nullopt, "300000", "100000"), 3);
  // A quota above the affinity does not add cores.
  EXPECT_EQ(UsableCoresFrom(2, "800000 100000", std::nullopt, std::nullopt), 2);
}

TEST(UsableCoresTest, TextThatDoesNotParseIsNoQuota) {
  EXPECT_EQ(UsableCoresFrom(4, "lots", std::nullopt, std::nullopt), 4);
  EXPECT_EQ(UsableCoresFrom(4, "100000 0", std::nullopt, std::nullopt), 4);
  EXPECT_EQ(UsableCoresFrom(4, std::nullopt, "x", "100000"), 4);
}

TEST(UsableCoresTest, AtLeastOneAndTheProcessHasSome) {
  EXPECT_GE(UsableCoresFrom(0, std::nullopt, std::nullopt, std::nullopt), 1);
  EXPECT_GE(UsableCores(), 1);
}

}  // namespace
}  // namespace gcvla

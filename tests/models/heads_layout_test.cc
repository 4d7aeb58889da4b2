// SplitHeads and MergeHeads (models/nn/heads_layout.h) against the torch
// ops they replace, bit for bit: a copy and a rounding are exact, so any
// difference is a bug.
#include "models/nn/heads_layout.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

namespace gcvla {
namespace {

// torch's SplitHeads: (B, S, parts*H*Dh) -> parts x (B, H, S, Dh).
std::vector<at::Tensor> TorchSplit(const at::Tensor& t, int64_t parts,
                                   int64_t heads) {
  const int64_t head_dim = t.size(2) / (parts * heads);
  return t.view({t.size(0), t.size(1), parts, heads, head_dim})
      .permute({2, 0, 3, 1, 4})
      .contiguous()
      .unbind(0);
}

class HeadsLayoutTest : public testing::Test {
 protected:
  void SetUp() override { at::manual_seed(0); }
  c10::InferenceMode inference_mode_;
};

TEST_F(HeadsLayoutTest, SplitIsTorchsPermutedCopyInFp32) {
  for (int64_t parts : {1, 2, 3}) {
    const at::Tensor t = at::randn({3, 7, parts * 4 * 8});
    const std::vector<at::Tensor> ours = SplitHeads(t, parts, 4, at::kFloat);
    const std::vector<at::Tensor> want = TorchSplit(t, parts, 4);
    ASSERT_EQ(ours.size(), size_t(parts));
    for (int64_t p = 0; p < parts; ++p) {
      EXPECT_TRUE(ours[p].is_contiguous());
      EXPECT_EQ(ours[p].sizes(), (std::vector<int64_t>{3, 4, 7, 8}));
      EXPECT_TRUE(at::equal(ours[p], want[p])) << "part " << p;
    }
  }
}

TEST_F(HeadsLayoutTest, TheFirstPartAloneIsScaledBeforeTheRounding) {
  const at::Tensor t = at::randn({2, 5, 3 * 2 * 16});
  const float scale = 1.0f / std::sqrt(16.0f);
  for (at::ScalarType type : {at::kFloat, at::kBFloat16}) {
    const std::vector<at::Tensor> ours = SplitHeads(t, 3, 2, type, scale);
    const std::vector<at::Tensor> want = TorchSplit(t, 3, 2);
    EXPECT_EQ(ours[0].scalar_type(), type);
    EXPECT_TRUE(at::equal(ours[0], want[0].mul(scale).to(type)));
    EXPECT_TRUE(at::equal(ours[1], want[1].to(type)));
    EXPECT_TRUE(at::equal(ours[2], want[2].to(type)));
  }
}

// Rounding to bf16 as Tensor::to does: nearest, ties to even, infinities
// kept, subnormals and the largest floats included; a NaN stays a NaN
// (its bits are not compared: torch's vectorized conversion writes 0xffff,
// its scalar one 0x7fc0, ours the NaN's own sign and payload, quiet).
TEST_F(HeadsLayoutTest, Bf16RoundingIsTensorTosOnEverySpecialValue) {
  const float inf = std::numeric_limits<float>::infinity();
  std::vector<float> values = {
      0.0f,
      -0.0f,
      1.0f,
      -3.0f,
      inf,
      -inf,
      std::numeric_limits<float>::quiet_NaN(),
      -std::numeric_limits<float>::quiet_NaN(),
      std::numeric_limits<float>::max(),
      -std::numeric_limits<float>::max(),
      std::numeric_limits<float>::min(),
      std::numeric_limits<float>::denorm_min(),
      1.0f + std::ldexp(1.0f, -8),          // a tie: to even (1)
      1.0f + 3 * std::ldexp(1.0f, -8),      // a tie: to even (up)
      1.0f + std::ldexp(1.0f, -8) + 1e-6f,  // past the tie
      65504.0f,
      3.4e38f,
      1e-40f,
      -1e-40f};
  while (values.size() % 8 != 0) values.push_back(0.5f);
  at::Tensor t = at::tensor(values).view({1, int64_t(values.size()) / 8, 8});
  t = at::cat({t, at::randn({1, t.size(1), 8}) * 1e3}, 2);  // and a spread
  const at::Tensor ours = SplitHeads(t, 1, 2, at::kBFloat16)[0];
  const at::Tensor want = TorchSplit(t, 1, 2)[0].to(at::kBFloat16);
  const at::Tensor nan = want.isnan();
  EXPECT_TRUE(at::equal(ours.isnan(), nan));
  EXPECT_EQ(nan.sum().item<int64_t>(), 2);
  // The bits elsewhere (+0 and -0 differ there, as they should).
  EXPECT_TRUE(at::equal(ours.view(at::kShort).masked_fill(nan, 0),
                        want.view(at::kShort).masked_fill(nan, 0)));
}

TEST_F(HeadsLayoutTest, MergeIsTorchsTransposeReshape) {
  const at::Tensor heads = at::randn({3 * 4, 6, 8});
  const at::Tensor want =
      heads.view({3, 4, 6, 8}).transpose(1, 2).reshape({3, 6, 32});
  const at::Tensor ours = MergeHeads(heads, 3, 4);
  EXPECT_TRUE(ours.is_contiguous());
  EXPECT_TRUE(at::equal(ours, want));
  // A strided input is read through its strides.
  const at::Tensor wide = at::randn({3 * 4, 6, 16});
  const at::Tensor strided = wide.narrow(2, 4, 8);
  EXPECT_TRUE(at::equal(
      MergeHeads(strided, 3, 4),
      strided.reshape({3, 4, 6, 8}).transpose(1, 2).reshape({3, 6, 32})));
}

TEST_F(HeadsLayoutTest, RefusesWhatItCannotSplitOrMerge) {
  EXPECT_THROW(SplitHeads(at::randn({2, 3, 10}), 3, 2, at::kFloat),
               c10::Error);  // 10 is not a multiple of 3 x 2
  EXPECT_THROW(
      SplitHeads(at::randn({2, 3, 12}).to(at::kDouble), 3, 2, at::kFloat),
      c10::Error);
  EXPECT_THROW(SplitHeads(at::randn({2, 3, 12}), 3, 2, at::kHalf), c10::Error);
  EXPECT_THROW(MergeHeads(at::randn({5, 3, 4}), 2, 2), c10::Error);  // 5 != 4
}

}  // namespace
}  // namespace gcvla

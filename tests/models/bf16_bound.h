// The bound on |bf16 - fp32| that the precision tests hold the bf16 path to
// (docs/MODELS.md "Precision" derives it): a quantity of scale S computed
// through M bf16 matmul stages differs from its fp32 value by at most
//   kTail * u * sqrt(M) * S            (x e when it went through the flow)
// with u = 2^-8 the unit roundoff of bf16 (8 significant bits). The Python
// fidelity test (tests/python/test_precision.py) uses the same numbers.
#ifndef GCVLA_TESTS_MODELS_BF16_BOUND_H_
#define GCVLA_TESTS_MODELS_BF16_BOUND_H_

#include <cmath>

#include "models/model_config.h"

namespace gcvla::testing_util {

inline constexpr double kBf16UnitRoundoff = 1.0 / 256;
// The largest of many (about 10^3) per-element errors of a normal spread:
// 5 sigma has a two-sided tail of 6e-7.
inline constexpr double kBf16Tail = 5.0;

// Stages on the longest chain of bf16 matmuls to the VLM's GC states: six
// per transformer block (fused q/k/v, the two attention products, out,
// fc1, fc2).
inline int VlmBf16Stages(const ModelConfig& c) {
  return 6 * (c.backbone_layers + c.gc_layers);
}

// ... to one flow velocity: the VLM, five in the reader (pool k/v, its two
// products and out, the blocks' k/v), at most 14 per action block (self,
// cross and reader attention: 4 each, fc1, fc2), in_proj and out_proj.
inline int VelocityBf16Stages(const ModelConfig& c) {
  return VlmBf16Stages(c) + 5 + 14 * c.action_layers + 2;
}

inline double Bf16Bound(int stages, double scale, bool through_flow) {
  return kBf16Tail * kBf16UnitRoundoff * std::sqrt(double(stages)) * scale *
         (through_flow ? std::exp(1.0) : 1.0);
}

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_MODELS_BF16_BOUND_H_

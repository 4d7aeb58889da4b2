// The 16-bit float formats a safetensors file may hold, to and from float:
// bfloat16 (8 exponent, 7 stored mantissa bits: float's upper half) and IEEE
// binary16 (5 exponent, 10 mantissa bits). Widening is exact; narrowing
// rounds to nearest, ties to even, and keeps NaN a NaN. Plain functions.
#ifndef GCVLA_MODELS_PACKAGE_HALF_FLOAT_H_
#define GCVLA_MODELS_PACKAGE_HALF_FLOAT_H_

#include <cstdint>
#include <cstring>

namespace gcvla {

float Bf16BitsToFloat(uint16_t bits);
float F16BitsToFloat(uint16_t bits);
// Inline and without a branch, so that a loop of it vectorizes
// (models/nn/heads_layout.cc converts every attention operand with it).
inline uint16_t FloatToBf16Bits(float value) {
  uint32_t bits;
  std::memcpy(&bits, &value, sizeof(bits));
  // Round to nearest even on the 16 bits dropped; a NaN keeps its sign and
  // payload, made quiet.
  const uint32_t rounded = (bits + 0x7fffu + ((bits >> 16) & 1u)) >> 16;
  const bool nan = (bits & 0x7fffffffu) > 0x7f800000u;
  return static_cast<uint16_t>(nan ? (bits >> 16) | 0x40u : rounded);
}
// Values beyond binary16's range (|x| >= 65520) become +-inf.
uint16_t FloatToF16Bits(float value);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_HALF_FLOAT_H_

#include "models/package/half_float.h"

#include <cmath>
#include <cstring>

namespace gcvla {
namespace {

uint32_t Bits(float value) {
  uint32_t bits;
  std::memcpy(&bits, &value, sizeof(bits));
  return bits;
}

float FromBits(uint32_t bits) {
  float value;
  std::memcpy(&value, &bits, sizeof(value));
  return value;
}

}  // namespace

float Bf16BitsToFloat(uint16_t bits) { return FromBits(uint32_t{bits} << 16); }

float F16BitsToFloat(uint16_t bits) {
  const uint32_t sign = uint32_t{bits & 0x8000u} << 16;
  const int exponent = (bits >> 10) & 0x1f;
  const uint32_t mantissa = bits & 0x3ffu;
  if (exponent == 0x1f) {  // inf or NaN
    return FromBits(sign | 0x7f800000u | (mantissa << 13));
  }
  // Normal: (1 + m / 2^10) 2^(e - 15); subnormal: m 2^-24. Both exact.
  const float magnitude =
      exponent == 0 ? std::ldexp(float(mantissa), -24)
                    : std::ldexp(float(mantissa | 0x400u), exponent - 25);
  return FromBits(sign | Bits(magnitude));
}

uint16_t FloatToF16Bits(float value) {
  const uint16_t sign = uint16_t((Bits(value) >> 16) & 0x8000u);
  if (std::isnan(value)) return uint16_t(sign | 0x7e00u);
  const float magnitude = std::fabs(value);
  if (magnitude >= 65520.0f) return uint16_t(sign | 0x7c00u);  // rounds to inf
  if (magnitude < std::ldexp(1.0f, -14)) {
    // Subnormal (or zero): a multiple of 2^-24; nearbyint rounds ties to
    // even under the default rounding mode.
    return uint16_t(sign | uint16_t(std::nearbyint(magnitude * 16777216.0f)));
  }
  int exponent;
  const float fraction = std::frexp(magnitude, &exponent);  // [0.5, 1)
  // 11 significant bits: fraction * 2^11 in [1024, 2048).
  uint32_t significand = uint32_t(std::nearbyint(fraction * 2048.0f));
  if (significand == 2048) {  // rounded up to the next power of two
    significand = 1024;
    ++exponent;
  }
  const uint32_t biased = uint32_t(exponent - 1 + 15);
  return uint16_t(sign | (biased << 10) | (significand - 1024));
}

}  // namespace gcvla

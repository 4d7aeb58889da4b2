// The 16-bit float formats a safetensors file may hold, to and from float:
// bfloat16 (8 exponent, 7 stored mantissa bits: float's upper half) and IEEE
// binary16 (5 exponent, 10 mantissa bits). Widening is exact; narrowing
// rounds to nearest, ties to even, and keeps NaN a NaN. Plain functions.
#ifndef GCVLA_MODELS_PACKAGE_HALF_FLOAT_H_
#define GCVLA_MODELS_PACKAGE_HALF_FLOAT_H_

#include <cstdint>

namespace gcvla {

float Bf16BitsToFloat(uint16_t bits);
float F16BitsToFloat(uint16_t bits);
uint16_t FloatToBf16Bits(float value);
// Values beyond binary16's range (|x| >= 65520) become +-inf.
uint16_t FloatToF16Bits(float value);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_HALF_FLOAT_H_

// Fp32Matmul: which kernel runs an fp32 Linear (ApplyLinear with an fp32
// weight): OpenBLAS through at::linear, or oneDNN's matmul primitive
// (OneDnnMatmul). Process-wide, like SetComputeThreads: set once before the
// model runs (gcvla_server's --fp32_matmul); reading it is lock-free.
// kAuto resolves by the rule of UseOneDnnForFp32Linear (docs/MODELS.md
// "fp32 matmul kernel" has its measured basis).
#ifndef GCVLA_MODELS_NN_FP32_MATMUL_H_
#define GCVLA_MODELS_NN_FP32_MATMUL_H_

#include <cstdint>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

enum class Fp32Matmul { kAuto, kOpenBlas, kOneDnn };

// "auto" / "openblas" / "onednn": the spelling of --fp32_matmul.
absl::string_view Fp32MatmulName(Fp32Matmul kernel);
// The inverse of Fp32MatmulName; INVALID_ARGUMENT quoting `text` otherwise.
absl::StatusOr<Fp32Matmul> ParseFp32Matmul(absl::string_view text);

// Sets the process-wide choice (default kAuto) and returns what it
// resolves to here (kOpenBlas or kOneDnn).
Fp32Matmul SetFp32Matmul(Fp32Matmul kernel);
// The choice in force, resolved (kOpenBlas or kOneDnn).
Fp32Matmul Fp32MatmulInEffect();

// The kAuto rule: true when oneDNN's fp32 matmul runs at AVX-512 or wider
// on this CPU (dnnl::get_effective_cpu_isa, so ONEDNN_MAX_CPU_ISA counts).
// Every shape class measured (tests/bench/fp32_matmul_bench.cc) was faster
// there; below AVX-512 nothing was measured and OpenBLAS stays.
bool OneDnnFp32MatmulWinsHere();

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_FP32_MATMUL_H_

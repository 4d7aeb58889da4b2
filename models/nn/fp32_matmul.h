// Fp32Matmul: which kernel runs an fp32 Linear (ApplyLinear with an fp32
// weight): OpenBLAS through at::linear, or oneDNN's matmul primitive
// (OneDnnMatmul). Process-wide, like SetComputeThreads: set once before the
// model runs (gcvla_server's --fp32_matmul); reading it is lock-free.
// kAuto picks per product by Fp32LinearOnOneDnn's rule (docs/MODELS.md
// "fp32 matmul kernel" has its measured basis).
#ifndef GCVLA_MODELS_NN_FP32_MATMUL_H_
#define GCVLA_MODELS_NN_FP32_MATMUL_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

enum class Fp32Matmul { kAuto, kOpenBlas, kOneDnn };

// "auto" / "openblas" / "onednn": the spelling of --fp32_matmul.
absl::string_view Fp32MatmulName(Fp32Matmul kernel);
// The inverse of Fp32MatmulName; INVALID_ARGUMENT quoting `text` otherwise.
absl::StatusOr<Fp32Matmul> ParseFp32Matmul(absl::string_view text);

// Sets the process-wide choice (default kAuto); returns `kernel`.
Fp32Matmul SetFp32Matmul(Fp32Matmul kernel);
// The choice in force (possibly kAuto).
Fp32Matmul Fp32MatmulChosen();

// kAuto's products: at most this many multiply-adds (M K N) stay on
// OpenBLAS. Measured basis (docs/measured/fp32_matmul_kernels.json, one
// thread, same run, 131 shape classes of tiny, small and base): up to 2^15
// the call's own cost decides (1 x 64 x 1: oneDNN 5.0 us, at::linear
// 4.2 us), and 20 of 26 shapes ran 0.80-0.97x OpenBLAS on oneDNN (the 6
// that won, 1.02-1.42x, are M = 1 products of a few us); above 2^15 none
// lost (1.00-2.49x), about 2x from 2^20 on.
inline constexpr int64_t kOpenBlasMaxMultiplyAdds = int64_t{1} << 15;

// The kAuto rule's first half: true when oneDNN's fp32 matmul runs at
// AVX-512 or wider here (dnnl::get_effective_cpu_isa, so ONEDNN_MAX_CPU_ISA
// counts). Below AVX-512 nothing was measured and OpenBLAS stays.
bool OneDnnFp32MatmulWinsHere();

// Whether an fp32 Linear of M x K times K x N runs on oneDNN under the
// choice in force: kOneDnn always, kOpenBlas never, kAuto where
// OneDnnFp32MatmulWinsHere() and M K N > kOpenBlasMaxMultiplyAdds.
bool Fp32LinearOnOneDnn(int64_t m, int64_t k, int64_t n);

// Whether fp32 attention (both products and the softmax) runs on
// OneDnnAttention under the choice in force: kOneDnn always, kOpenBlas
// never (libtorch's bmm and softmax), kAuto where
// OneDnnFp32MatmulWinsHere(). Measured basis (inprocess_bench, one
// thread, same run): small 1.52x at batch 16, tiny 1.67x, base 1.27x at
// batch 1 (docs/MODELS.md "fp32 matmul kernel").
bool Fp32AttentionOnOneDnn();

// The choice in force in words, for the start-up log: "openblas",
// "onednn", or for kAuto what it resolved to here.
std::string DescribeFp32Matmul();

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_FP32_MATMUL_H_

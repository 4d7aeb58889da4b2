#include "models/nn/fp32_matmul.h"

#include <atomic>

#include "absl/strings/str_cat.h"
#include "dnnl.hpp"

namespace gcvla {
namespace {

std::atomic<Fp32Matmul>& Chosen() {
  static std::atomic<Fp32Matmul> chosen{Fp32Matmul::kAuto};
  return chosen;
}

}  // namespace

absl::string_view Fp32MatmulName(Fp32Matmul kernel) {
  switch (kernel) {
    case Fp32Matmul::kAuto:
      return "auto";
    case Fp32Matmul::kOpenBlas:
      return "openblas";
    case Fp32Matmul::kOneDnn:
      return "onednn";
  }
  return "auto";
}

absl::StatusOr<Fp32Matmul> ParseFp32Matmul(absl::string_view text) {
  for (Fp32Matmul kernel :
       {Fp32Matmul::kAuto, Fp32Matmul::kOpenBlas, Fp32Matmul::kOneDnn}) {
    if (text == Fp32MatmulName(kernel)) return kernel;
  }
  return absl::InvalidArgumentError(absl::StrCat(
      "fp32_matmul must be auto, openblas or onednn, got '", text, "'"));
}

bool OneDnnFp32MatmulWinsHere() {
  // Measured basis (docs/measured/fp32_matmul_*.json, one thread, same run):
  // on the AVX-512 EPYC hosts oneDNN's brgemm fp32 matmul ran every model
  // shape class, 1 x 64 x 64 to 16000 x 128 x 512, at about 2x OpenBLAS's
  // Haswell kernel; no class lost, so the rule has no shape bound.
  static const bool wins =
      dnnl::get_effective_cpu_isa() >= dnnl::cpu_isa::avx512_core;
  return wins;
}

Fp32Matmul SetFp32Matmul(Fp32Matmul kernel) {
  Chosen().store(kernel, std::memory_order_relaxed);
  return Fp32MatmulInEffect();
}

Fp32Matmul Fp32MatmulInEffect() {
  const Fp32Matmul kernel = Chosen().load(std::memory_order_relaxed);
  if (kernel != Fp32Matmul::kAuto) return kernel;
  return OneDnnFp32MatmulWinsHere() ? Fp32Matmul::kOneDnn
                                    : Fp32Matmul::kOpenBlas;
}

}  // namespace gcvla

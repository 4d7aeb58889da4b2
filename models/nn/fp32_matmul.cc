#include "models/nn/fp32_matmul.h"

#include <atomic>

#include "absl/strings/str_cat.h"
#include "models/nn/onednn_matmul.h"

namespace gcvla {
namespace {

std::atomic<Fp32Matmul>& Chosen() {
  static std::atomic<Fp32Matmul> chosen{Fp32Matmul::kAuto};
  return chosen;
}

// kOneDnn: oneDNN; kOpenBlas: torch's kernels; kAuto: `automatic`.
bool OnOneDnnUnder(Fp32Matmul chosen, bool automatic) {
  switch (chosen) {
    case Fp32Matmul::kOneDnn:
      return true;
    case Fp32Matmul::kOpenBlas:
      return false;
    case Fp32Matmul::kAuto:
      break;
  }
  return automatic;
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
  // Measured on the AVX-512 EPYC hosts (see kOpenBlasMaxMultiplyAdds):
  // oneDNN's brgemm kernel (brg:avx512_core) against OpenBLAS's Haswell one.
  return OneDnnMatmul::RunsAvx512Here();
}

Fp32Matmul SetFp32Matmul(Fp32Matmul kernel) {
  Chosen().store(kernel, std::memory_order_relaxed);
  return kernel;
}

Fp32Matmul Fp32MatmulChosen() {
  return Chosen().load(std::memory_order_relaxed);
}

bool Fp32LinearOnOneDnn(int64_t m, int64_t k, int64_t n) {
  return OnOneDnnUnder(
      Fp32MatmulChosen(),
      OneDnnFp32MatmulWinsHere() && m * k * n > kOpenBlasMaxMultiplyAdds);
}

bool Fp32AttentionOnOneDnn() {
  return OnOneDnnUnder(Fp32MatmulChosen(), OneDnnFp32MatmulWinsHere());
}

std::string DescribeFp32Matmul() {
  const Fp32Matmul chosen = Fp32MatmulChosen();
  if (chosen != Fp32Matmul::kAuto) return std::string(Fp32MatmulName(chosen));
  if (!OneDnnFp32MatmulWinsHere()) {
    return "openblas (auto: oneDNN runs below AVX-512 here)";
  }
  return absl::StrCat("onednn above ", kOpenBlasMaxMultiplyAdds,
                      " multiply-adds, openblas up to it (auto)");
}

}  // namespace gcvla

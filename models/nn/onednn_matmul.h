// OneDnnMatmul: fp32 y = x W^T + b through oneDNN's matmul primitive on
// plain row-major memory: x as M x K ("ab"), W as torch stores it (N x K,
// described to oneDNN as K x N "ba", so no reorder), the bias fused. With a
// bf16 W, x is rounded to bf16 and the product accumulated and written in
// fp32 (the bias added in fp32): one call where libtorch's bf16 linear
// writes a bf16 product that is then widened and biased.
// LinearGelu fuses GELU into a bf16 product and writes bf16: an MLP's
// hidden activation, which only the next bf16 product reads.
// Owns a cache of primitives keyed by (M, K, N, bias, bf16, gelu), each
// created on first use and kept; a full cache (Options::max_primitives) is
// cleared first.
// Thread-safe: the cache is under a mutex; each call executes on the calling
// thread's own stream and scratchpad, with libtorch's intra-op thread count.
#ifndef GCVLA_MODELS_NN_ONEDNN_MATMUL_H_
#define GCVLA_MODELS_NN_ONEDNN_MATMUL_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "models/nn/onednn_runtime.h"
#include "models/nn/torch_includes.h"

namespace gcvla {

class OneDnnMatmul {
 public:
  struct Options {
    int max_primitives = 512;  // cached primitives (Key), at most
  };
  using Stats = OneDnnCacheStats;
  // One cached primitive: its shape and oneDNN's name for the kernel it
  // picked (e.g. "brg:avx512_core"), for benchmarks and tests.
  struct CachedShape {
    int64_t m = 0, k = 0, n = 0;
    bool bias = false;
    bool bf16 = false;  // bf16 operands (the weight's type)
    bool gelu = false;  // LinearGelu's: GELU fused, bf16 result
    std::string implementation;
  };

  // INVALID_ARGUMENT quoting max_primitives when it is below 1.
  static absl::StatusOr<std::unique_ptr<OneDnnMatmul>> Create(
      const Options& options);
  // The process-wide instance ApplyLinear uses (default Options).
  static OneDnnMatmul& Shared();

  ~OneDnnMatmul();

  // True when Linear takes these operands: CPU x with at least one
  // dimension and its last dimension K, fp32 (or bf16 with a bf16 weight),
  // a contiguous fp32 or bf16 N x K weight, and an undefined or contiguous
  // fp32 bias of N.
  static bool Takes(const torch::Tensor& x, const torch::Tensor& weight,
                    const torch::Tensor& bias);
  // True when oneDNN runs at AVX-512 or wider here
  // (dnnl::get_effective_cpu_isa, so ONEDNN_MAX_CPU_ISA counts): where it
  // has a bf16 matmul (below it oneDNN 2.6 has none and a bf16 Linear
  // would throw), and where its fp32 one was measured faster than
  // OpenBLAS (OneDnnFp32MatmulWinsHere).
  static bool RunsAvx512Here();
  // at::linear(x, weight, bias) for operands that Takes(), in fp32 (with a
  // bf16 weight, of x rounded to bf16); x of any rank and strides (made
  // contiguous first), y of x's shape with K -> N. Under autograd the
  // forward is this same product (the same bits) and the backward torch's
  // matmuls.
  torch::Tensor Linear(const torch::Tensor& x, const torch::Tensor& weight,
                       const torch::Tensor& bias);
  // GELU(x W^T + b) (erf form, at::gelu's default) for a bf16 weight that
  // Takes(), unrecorded: the product, the bias and GELU in fp32, the result
  // rounded to bf16, in one call. The values at::gelu of Linear's product
  // rounds to bf16, up to GELU's own last fp32 bits (oneDNN's erf is not
  // libm's). Throws c10::Error for an fp32 weight or under autograd.
  torch::Tensor LinearGelu(const torch::Tensor& x, const torch::Tensor& weight,
                           const torch::Tensor& bias);

  Stats stats() const;
  std::vector<CachedShape> Cached() const;

 private:
  struct Key {
    int64_t m, k, n;
    bool bias;
    bool bf16;
    bool gelu;
    bool operator==(const Key& o) const {
      return m == o.m && k == o.k && n == o.n && bias == o.bias &&
             bf16 == o.bf16 && gelu == o.gelu;
    }
    template <typename H>
    friend H AbslHashValue(H h, const Key& key) {
      return H::combine(std::move(h), key.m, key.k, key.n, key.bias, key.bf16,
                        key.gelu);
    }
  };
  struct Primitive;  // dnnl objects, kept out of this header

  explicit OneDnnMatmul(const Options& options);
  static std::shared_ptr<Primitive> Make(const Key& key);
  // The unrecorded product of Linear (gelu false) or LinearGelu.
  torch::Tensor Run(const torch::Tensor& x, const torch::Tensor& weight,
                    const torch::Tensor& bias, bool gelu);

  OneDnnCache<Key, Primitive> primitives_;
};

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_ONEDNN_MATMUL_H_

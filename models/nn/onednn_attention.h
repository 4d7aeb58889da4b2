// OneDnnAttention: softmax(q k^T + bias) v for a chunk of (row, head)
// pairs that share one key bias, in three oneDNN primitives: fp32 wherever
// oneDNN runs, bf16 where it runs AVX-512 (OneDnnMatmul::RunsAvx512Here;
// AttentionImpl decides where it is used). The scores product writes fp32
// with the key bias fused (its matmul bias, broadcast over the queries);
// oneDNN's softmax reads them and writes the probabilities in the operand type
// (fp32 in place, or bf16: the operand the value product would round them
// to); the value product writes fp32. With bf16 operands both products
// multiply bf16 values and accumulate in fp32: the scores are never
// rounded to bf16, and no pass converts them.
// Owns a cache of the three primitives keyed by shape.
// Thread-safe: as OneDnnMatmul.
#ifndef GCVLA_MODELS_NN_ONEDNN_ATTENTION_H_
#define GCVLA_MODELS_NN_ONEDNN_ATTENTION_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "models/nn/onednn_runtime.h"
#include "models/nn/torch_includes.h"

namespace gcvla {

class OneDnnAttention {
 public:
  struct Options {
    int max_primitives = 512;  // cached shapes (Key), at most
  };
  using Stats = OneDnnCacheStats;

  // INVALID_ARGUMENT quoting max_primitives when it is below 1.
  static absl::StatusOr<std::unique_ptr<OneDnnAttention>> Create(
      const Options& options);
  // The process-wide instance AttentionImpl uses (default Options).
  static OneDnnAttention& Shared();

  ~OneDnnAttention();

  // True when Attend takes these: CPU, contiguous q (n, T, Dh), k and v
  // (n, S, Dh), all fp32 or all bf16, with n, T, S and Dh at least 1, and
  // an undefined or contiguous fp32 bias of S keys (any shape whose last
  // dimension is S and whose other dimensions are 1), the same for all n
  // pairs.
  static bool Takes(const torch::Tensor& q, const torch::Tensor& k,
                    const torch::Tensor& v, const torch::Tensor& bias);
  // Writes softmax(q k^T + bias) v, (n, T, Dh), into `out`: fp32,
  // contiguous. Unrecorded (autograd sees none of it). Throws c10::Error
  // for operands that Takes() refuses.
  void Attend(const torch::Tensor& q, const torch::Tensor& k,
              const torch::Tensor& v, const torch::Tensor& bias,
              torch::Tensor& out);

  Stats stats() const;
  // oneDNN's names for the kernels of each cached shape ("scores softmax
  // values", e.g. "brg:avx512_core_bf16 jit:avx512_core brg:..."), for
  // tests and benchmarks.
  std::vector<std::string> Implementations() const;

 private:
  struct Key {
    int64_t n, queries, keys, head_dim;
    bool bias;
    bool bf16;
    bool operator==(const Key& o) const {
      return n == o.n && queries == o.queries && keys == o.keys &&
             head_dim == o.head_dim && bias == o.bias && bf16 == o.bf16;
    }
    template <typename H>
    friend H AbslHashValue(H h, const Key& key) {
      return H::combine(std::move(h), key.n, key.queries, key.keys,
                        key.head_dim, key.bias, key.bf16);
    }
  };
  struct Primitives;  // dnnl objects, kept out of this header

  explicit OneDnnAttention(const Options& options);
  static std::shared_ptr<Primitives> Make(const Key& key);

  OneDnnCache<Key, Primitives> primitives_;
};

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_ONEDNN_ATTENTION_H_

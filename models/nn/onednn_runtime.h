// What every oneDNN kernel of models/nn shares: the CPU engine, the calling
// thread's stream and scratchpad, the thread count, and a bounded cache of
// primitives by shape.
// Thread-safety: the engine is created once; streams and scratchpads are
// per thread; OneDnnCache is safe to use from several threads at once.
#ifndef GCVLA_MODELS_NN_ONEDNN_RUNTIME_H_
#define GCVLA_MODELS_NN_ONEDNN_RUNTIME_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/synchronization/mutex.h"
#include "dnnl.hpp"

namespace gcvla {

const dnnl::engine& OneDnnCpuEngine();

// The calling thread's stream.
dnnl::stream& OneDnnThreadStream();

// The calling thread's scratchpad, at least `bytes` long (grown to the
// largest asked; valid until the thread's next call).
void* OneDnnThreadScratchpad(int64_t bytes);

// Sets oneDNN's thread count for the calling thread to libtorch's intra-op
// count. oneDNN (Debian's build: OpenMP) threads as the calling thread's
// OpenMP setting says, and libtorch sets that only on threads that ran one
// of its own kernels (SetComputeThreads).
void OneDnnUseTorchThreads();

// `primitive` on the calling thread's stream, waited for.
void OneDnnExecute(const dnnl::primitive& primitive,
                   const std::unordered_map<int, dnnl::memory>& args);

// Counters of a OneDnnCache.
struct OneDnnCacheStats {
  int64_t primitives_created = 0;  // cache misses so far
  int64_t cache_hits = 0;
  int64_t cached = 0;  // entries held now
};

// Primitives by Key (hashable with absl), each created on first use and
// kept; a full cache (max_entries) is cleared before it takes the next.
template <typename Key, typename Value>
class OneDnnCache {
 public:
  explicit OneDnnCache(int max_entries) : max_entries_(max_entries) {}

  // The cached value of `key`, or make()'s, created outside the lock (it
  // takes hundreds of microseconds): a racing thread may make the same
  // one, and the first inserted is kept.
  std::shared_ptr<const Value> Find(
      const Key& key, const std::function<std::shared_ptr<Value>()>& make) {
    {
      absl::MutexLock lock(&mu_);
      if (auto it = entries_.find(key); it != entries_.end()) {
        ++stats_.cache_hits;
        return it->second;
      }
    }
    std::shared_ptr<const Value> made = make();
    absl::MutexLock lock(&mu_);
    if (static_cast<int>(entries_.size()) >= max_entries_) entries_.clear();
    auto [it, inserted] = entries_.emplace(key, std::move(made));
    if (inserted) ++stats_.primitives_created;
    stats_.cached = static_cast<int64_t>(entries_.size());
    return it->second;
  }

  OneDnnCacheStats stats() const {
    absl::MutexLock lock(&mu_);
    return stats_;
  }

  // Every entry, for benchmarks and tests.
  std::vector<std::pair<Key, std::shared_ptr<const Value>>> Entries() const {
    absl::MutexLock lock(&mu_);
    return {entries_.begin(), entries_.end()};
  }

 private:
  const int max_entries_;
  mutable absl::Mutex mu_;
  absl::flat_hash_map<Key, std::shared_ptr<const Value>> entries_
      ABSL_GUARDED_BY(mu_);
  OneDnnCacheStats stats_ ABSL_GUARDED_BY(mu_);
};

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_ONEDNN_RUNTIME_H_

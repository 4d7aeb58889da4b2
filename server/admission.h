// Admission: the check a request meets before it is decoded. There must be
// room for it in the batch queue, counting the requests being decoded at
// this moment, and at most max_concurrent_decodes requests are decoded at
// once. A refusal is RESOURCE_EXHAUSTED and costs no decode, so a flood of
// large images cannot make the server decode more than it can queue. The
// scheduler still enforces its own bound when the decoded request arrives.
// Thread-safe: one atomic counter.
#ifndef GCVLA_SERVER_ADMISSION_H_
#define GCVLA_SERVER_ADMISSION_H_

#include <atomic>
#include <cstddef>
#include <utility>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"

namespace gcvla {

class Admission {
 public:
  // Held while one request is decoded; gives its slot back when destroyed.
  class Slot {
   public:
    Slot(Slot&& other) noexcept
        : decoding_(std::exchange(other.decoding_, nullptr)) {}
    Slot& operator=(Slot&&) = delete;
    ~Slot() {
      if (decoding_ != nullptr) decoding_->fetch_sub(1);
    }

   private:
    friend class Admission;
    explicit Slot(std::atomic<int>* decoding) : decoding_(decoding) {}
    std::atomic<int>* decoding_;
  };

  // Both at least 1 (PolicyServer validates the flags).
  Admission(int max_concurrent_decodes, int max_queue_size)
      : max_concurrent_decodes_(max_concurrent_decodes),
        max_queue_size_(max_queue_size) {}

  // A decode slot, given `queue_depth` requests queued now.
  absl::StatusOr<Slot> Admit(size_t queue_depth) {
    int decoding = decoding_.load();
    do {
      if (decoding >= max_concurrent_decodes_) {
        return absl::ResourceExhaustedError(
            absl::StrCat("server is decoding ", decoding,
                         " requests already (max_concurrent_decodes = ",
                         max_concurrent_decodes_, "); retry with backoff"));
      }
      if (queue_depth + decoding >= static_cast<size_t>(max_queue_size_)) {
        return absl::ResourceExhaustedError(absl::StrCat(
            "batch queue is full: ", queue_depth, " tasks queued and ",
            decoding, " being decoded (max_queue_size = ", max_queue_size_,
            ")"));
      }
    } while (!decoding_.compare_exchange_weak(decoding, decoding + 1));
    return Slot(&decoding_);
  }

  // Requests being decoded now.
  int decoding() const { return decoding_.load(); }

 private:
  const int max_concurrent_decodes_;
  const int max_queue_size_;
  std::atomic<int> decoding_{0};
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_ADMISSION_H_

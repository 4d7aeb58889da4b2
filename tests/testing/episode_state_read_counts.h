// ScopedEpisodeStateReadCounts: while alive, counts every
// EpisodeStateCodec::Parse() and every tag check in the process, so a test
// can pin how often one request's state is read. One at a time per process
// (the hook is a process-wide pointer); not for tests that run servers
// side by side with other work it would count.
#ifndef GCVLA_TESTS_TESTING_EPISODE_STATE_READ_COUNTS_H_
#define GCVLA_TESTS_TESTING_EPISODE_STATE_READ_COUNTS_H_

#include <cstdint>

#include "server/episode_state_codec.h"

namespace gcvla {
namespace testing_util {

class ScopedEpisodeStateReadCounts {
 public:
  ScopedEpisodeStateReadCounts() {
    EpisodeStateCodec::SetReadCountsForTest(&counts_);
  }
  ~ScopedEpisodeStateReadCounts() {
    EpisodeStateCodec::SetReadCountsForTest(nullptr);
  }
  ScopedEpisodeStateReadCounts(const ScopedEpisodeStateReadCounts&) = delete;
  ScopedEpisodeStateReadCounts& operator=(const ScopedEpisodeStateReadCounts&) =
      delete;

  int64_t parses() const { return counts_.parses.load(); }
  int64_t tag_checks() const { return counts_.tag_checks.load(); }

 private:
  EpisodeStateCodec::ReadCounts counts_;
};

}  // namespace testing_util
}  // namespace gcvla

#endif  // GCVLA_TESTS_TESTING_EPISODE_STATE_READ_COUNTS_H_

// StreamIdleTimer: closes a StreamActions stream that waits too long for
// its client's next message. The reactor Arm()s it when it starts a read and
// Disarm()s it when the read completes; a wait that lasts `timeout` runs
// `on_idle` once, on a gRPC thread (a grpc::Alarm callback), and from then
// on every Disarm() says the stream is the timer's to finish. Owned by one
// reactor: an alarm that fires after the timer is gone, or for a wait that
// ended, does nothing. Arm() and Disarm() from the reactor's reactions, one
// at a time; on_idle may run concurrently with them.
#ifndef GCVLA_SERVER_STREAM_IDLE_TIMER_H_
#define GCVLA_SERVER_STREAM_IDLE_TIMER_H_

#include <grpcpp/alarm.h>

#include <cstdint>
#include <functional>
#include <memory>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace gcvla {

class StreamIdleTimer {
 public:
  // `on_idle` ends the stream (Finish); the reactor may be gone once it has
  // returned, so it must touch nothing of the reactor after its Finish.
  // `timeout` InfiniteDuration: never idle.
  StreamIdleTimer(absl::Duration timeout, std::function<void()> on_idle);
  ~StreamIdleTimer();
  StreamIdleTimer(const StreamIdleTimer&) = delete;
  StreamIdleTimer& operator=(const StreamIdleTimer&) = delete;

  // A wait for the next message begins.
  void Arm();
  // The wait ended (the read completed). True: the stream is the caller's
  // as before; false: it went idle first and on_idle finishes it, so the
  // caller must not.
  bool Disarm();

 private:
  // What an alarm callback may read after the timer is gone.
  struct Shared {
    absl::Mutex mu;
    uint64_t waiting ABSL_GUARDED_BY(mu) = 0;  // the armed wait; 0: none
    bool idle ABSL_GUARDED_BY(mu) = false;     // on_idle claimed the stream
    bool gone ABSL_GUARDED_BY(mu) = false;     // the timer was destroyed
    std::function<void()> on_idle;
  };
  static void OnAlarm(const std::weak_ptr<Shared>& weak, uint64_t wait,
                      bool fired);
  // Cancels alarm_ (if still set) and lets go of it.
  void DropAlarm();

  const absl::Duration timeout_;
  const std::shared_ptr<Shared> shared_;
  uint64_t waits_ = 0;
  // One per wait: an alarm cannot be set again before its callback ran.
  // Its callback holds it too, until it has run: whichever lets go last
  // destroys it, so the thread that frees the callback is ordered after
  // the one that ran it (gRPC's own reference count, inside libgrpc++, is
  // one TSan cannot see).
  std::shared_ptr<grpc::Alarm> alarm_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_STREAM_IDLE_TIMER_H_

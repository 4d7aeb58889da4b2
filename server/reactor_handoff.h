// ReactorHandoff: tells ThreadSanitizer about an ordering gRPC's callback API
// guarantees but makes partly inside libgrpc++, where TSan cannot see it:
// every reaction of a reactor (OnReadDone, OnWriteDone, OnCancel) has
// returned before its OnDone starts ("OnDone is called after all other
// reactions have completed"). A reaction holds a HandOffOnReturn, OnDone
// calls TakeOver first; outside a TSan build both are empty. They add that
// edge and hide nothing else: an access gRPC does not order (the worker
// touching a reactor after its Finish, say) still races
// (docs/RELIABILITY.md). Any thread.
#ifndef GCVLA_SERVER_REACTOR_HANDOFF_H_
#define GCVLA_SERVER_REACTOR_HANDOFF_H_

#if defined(__SANITIZE_THREAD__)
#define GCVLA_TSAN_BUILD 1
#elif defined(__has_feature)
#if __has_feature(thread_sanitizer)
#define GCVLA_TSAN_BUILD 1
#endif
#endif

#ifdef GCVLA_TSAN_BUILD
extern "C" void __tsan_acquire(void* addr);
extern "C" void __tsan_release(void* addr);
#endif

namespace gcvla {

inline void HandOff(void* reactor) {
#ifdef GCVLA_TSAN_BUILD
  __tsan_release(reactor);
#else
  (void)reactor;
#endif
}

inline void TakeOver(void* reactor) {
#ifdef GCVLA_TSAN_BUILD
  __tsan_acquire(reactor);
#else
  (void)reactor;
#endif
}

// Hands the reactor off when the reaction that holds it returns, on every
// path out of it.
class HandOffOnReturn {
 public:
  explicit HandOffOnReturn(void* reactor) : reactor_(reactor) {}
  ~HandOffOnReturn() { HandOff(reactor_); }
  HandOffOnReturn(const HandOffOnReturn&) = delete;
  HandOffOnReturn& operator=(const HandOffOnReturn&) = delete;

 private:
  void* const reactor_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_REACTOR_HANDOFF_H_

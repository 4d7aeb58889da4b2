// Makes ThreadSanitizer see abseil's locks. Debian's libabsl is built
// without -fsanitize=thread, so its Mutex, CondVar and Notification
// synchronize through atomics and futexes TSan never observes: every
// absl::Mutex in our code and in gRPC (grpc_core::Mutex is an absl::Mutex)
// would look like no lock at all, and every guarded member a race.
//
// This library, preloaded into the TSan test processes (tests/sanitize/
// run.sh sets LD_PRELOAD), interposes their out-of-line entry points, calls
// the real ones (dlsym RTLD_NEXT), and tells TSan what they did: acquiring a
// Mutex is a __tsan_acquire on its address, releasing it a __tsan_release, a
// wait (Await, CondVar::Wait) releases and then reacquires it, and the
// Condition a wait evaluates (with the Mutex held, on whichever thread
// abseil picks) is evaluated as a critical section of its own. This adds
// the happens-before edges the locks really create and no others; it hides
// no report. The calls resolve to this library because the executable and
// every library (libabsl's own internal calls included) reach these
// functions through the PLT.
//
// These definitions are the lock primitives themselves: the analysis
// cannot see that the real functions they call take and release the lock.
#pragma clang diagnostic ignored "-Wthread-safety-analysis"

#include <dlfcn.h>

#include <cstdio>
#include <cstdlib>

#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"

// TSan's annotation entry points, weak: LD_PRELOAD reaches every process
// ctest starts (ctest itself, shells, openssl), and in those without TSan
// these stay null and the wrappers only forward.
extern "C" {
void __tsan_acquire(void* addr) __attribute__((weak));
void __tsan_release(void* addr) __attribute__((weak));
}

namespace {

template <typename Fn>
Fn Real(const char* symbol) {
  void* fn = dlsym(RTLD_NEXT, symbol);
  if (fn == nullptr) {
    std::fprintf(stderr,
                 "tsan_absl_sync: %s not found in libabsl (another abseil "
                 "version? update tests/sanitize/tsan_absl_sync.cc)\n",
                 symbol);
    std::abort();
  }
  return reinterpret_cast<Fn>(fn);
}

void Acquired(const void* mu) {
  if (__tsan_acquire != nullptr) __tsan_acquire(const_cast<void*>(mu));
}
void Releasing(const void* mu) {
  if (__tsan_release != nullptr) __tsan_release(const_cast<void*>(mu));
}

using absl::Condition;
using absl::CondVar;
using absl::Duration;
using absl::Mutex;
using absl::Time;

// abseil evaluates a Condition with the Mutex held, on the waiting thread
// or on the one unlocking; TSan sees that evaluation as a critical section
// of its own.
struct HeldCondition {
  const Condition* condition;
  const Mutex* mu;
  static bool Eval(HeldCondition* held) {
    Acquired(held->mu);
    const bool met = held->condition->Eval();
    Releasing(held->mu);
    return met;
  }
};

}  // namespace

// The mangled names are abseil 20220623's in Debian's inline namespace
// (absl::debian3); ABSL_NAMESPACE_BEGIN gives the definitions the same.
#define GCVLA_ABSL_SYMBOL(name) "_ZN4absl7debian3" name

namespace absl {
ABSL_NAMESPACE_BEGIN

void Mutex::Lock() {
  static auto real = Real<void (*)(Mutex*)>(GCVLA_ABSL_SYMBOL("5Mutex4LockEv"));
  real(this);
  Acquired(this);
}

void Mutex::ReaderLock() {
  static auto real =
      Real<void (*)(Mutex*)>(GCVLA_ABSL_SYMBOL("5Mutex10ReaderLockEv"));
  real(this);
  Acquired(this);
}

bool Mutex::TryLock() {
  static auto real =
      Real<bool (*)(Mutex*)>(GCVLA_ABSL_SYMBOL("5Mutex7TryLockEv"));
  const bool locked = real(this);
  if (locked) Acquired(this);
  return locked;
}

bool Mutex::ReaderTryLock() {
  static auto real =
      Real<bool (*)(Mutex*)>(GCVLA_ABSL_SYMBOL("5Mutex13ReaderTryLockEv"));
  const bool locked = real(this);
  if (locked) Acquired(this);
  return locked;
}

void Mutex::Unlock() {
  static auto real =
      Real<void (*)(Mutex*)>(GCVLA_ABSL_SYMBOL("5Mutex6UnlockEv"));
  Releasing(this);
  real(this);
}

void Mutex::ReaderUnlock() {
  static auto real =
      Real<void (*)(Mutex*)>(GCVLA_ABSL_SYMBOL("5Mutex12ReaderUnlockEv"));
  Releasing(this);
  real(this);
}

void Mutex::LockWhen(const Condition& cond) {
  static auto real = Real<void (*)(Mutex*, const Condition&)>(
      GCVLA_ABSL_SYMBOL("5Mutex8LockWhenERKNS0_9ConditionE"));
  HeldCondition held{&cond, this};
  real(this, Condition(&HeldCondition::Eval, &held));
  Acquired(this);
}

void Mutex::ReaderLockWhen(const Condition& cond) {
  static auto real = Real<void (*)(Mutex*, const Condition&)>(
      GCVLA_ABSL_SYMBOL("5Mutex14ReaderLockWhenERKNS0_9ConditionE"));
  HeldCondition held{&cond, this};
  real(this, Condition(&HeldCondition::Eval, &held));
  Acquired(this);
}

bool Mutex::LockWhenWithTimeout(const Condition& cond, Duration timeout) {
  static auto real =
      Real<bool (*)(Mutex*, const Condition&, Duration)>(GCVLA_ABSL_SYMBOL(
          "5Mutex19LockWhenWithTimeoutERKNS0_9ConditionENS0_8DurationE"));
  HeldCondition held{&cond, this};
  const bool met = real(this, Condition(&HeldCondition::Eval, &held), timeout);
  Acquired(this);  // held either way
  return met;
}

bool Mutex::LockWhenWithDeadline(const Condition& cond, Time deadline) {
  static auto real =
      Real<bool (*)(Mutex*, const Condition&, Time)>(GCVLA_ABSL_SYMBOL(
          "5Mutex20LockWhenWithDeadlineERKNS0_9ConditionENS0_4TimeE"));
  HeldCondition held{&cond, this};
  const bool met = real(this, Condition(&HeldCondition::Eval, &held), deadline);
  Acquired(this);
  return met;
}

bool Mutex::ReaderLockWhenWithTimeout(const Condition& cond, Duration timeout) {
  static auto real = Real<bool (*)(Mutex*, const Condition&, Duration)>(
      GCVLA_ABSL_SYMBOL("5Mutex25ReaderLockWhenWithTimeoutERKNS0_"
                        "9ConditionENS0_8DurationE"));
  HeldCondition held{&cond, this};
  const bool met = real(this, Condition(&HeldCondition::Eval, &held), timeout);
  Acquired(this);
  return met;
}

bool Mutex::ReaderLockWhenWithDeadline(const Condition& cond, Time deadline) {
  static auto real = Real<bool (*)(Mutex*, const Condition&, Time)>(
      GCVLA_ABSL_SYMBOL("5Mutex26ReaderLockWhenWithDeadlineERKNS0_"
                        "9ConditionENS0_4TimeE"));
  HeldCondition held{&cond, this};
  const bool met = real(this, Condition(&HeldCondition::Eval, &held), deadline);
  Acquired(this);
  return met;
}

void Mutex::Await(const Condition& cond) {
  static auto real = Real<void (*)(Mutex*, const Condition&)>(
      GCVLA_ABSL_SYMBOL("5Mutex5AwaitERKNS0_9ConditionE"));
  Releasing(this);
  HeldCondition held{&cond, this};
  real(this, Condition(&HeldCondition::Eval, &held));
  Acquired(this);
}

bool Mutex::AwaitWithTimeout(const Condition& cond, Duration timeout) {
  static auto real =
      Real<bool (*)(Mutex*, const Condition&, Duration)>(GCVLA_ABSL_SYMBOL(
          "5Mutex16AwaitWithTimeoutERKNS0_9ConditionENS0_8DurationE"));
  Releasing(this);
  HeldCondition held{&cond, this};
  const bool met = real(this, Condition(&HeldCondition::Eval, &held), timeout);
  Acquired(this);
  return met;
}

bool Mutex::AwaitWithDeadline(const Condition& cond, Time deadline) {
  static auto real =
      Real<bool (*)(Mutex*, const Condition&, Time)>(GCVLA_ABSL_SYMBOL(
          "5Mutex17AwaitWithDeadlineERKNS0_9ConditionENS0_4TimeE"));
  Releasing(this);
  HeldCondition held{&cond, this};
  const bool met = real(this, Condition(&HeldCondition::Eval, &held), deadline);
  Acquired(this);
  return met;
}

void CondVar::Wait(Mutex* mu) {
  static auto real = Real<void (*)(CondVar*, Mutex*)>(
      GCVLA_ABSL_SYMBOL("7CondVar4WaitEPNS0_5MutexE"));
  Releasing(mu);
  real(this, mu);
  Acquired(mu);
}

bool CondVar::WaitWithTimeout(Mutex* mu, Duration timeout) {
  static auto real =
      Real<bool (*)(CondVar*, Mutex*, Duration)>(GCVLA_ABSL_SYMBOL(
          "7CondVar15WaitWithTimeoutEPNS0_5MutexENS0_8DurationE"));
  Releasing(mu);
  const bool timed_out = real(this, mu, timeout);
  Acquired(mu);
  return timed_out;
}

bool CondVar::WaitWithDeadline(Mutex* mu, Time deadline) {
  static auto real = Real<bool (*)(CondVar*, Mutex*, Time)>(
      GCVLA_ABSL_SYMBOL("7CondVar16WaitWithDeadlineEPNS0_5MutexENS0_4TimeE"));
  Releasing(mu);
  const bool timed_out = real(this, mu, deadline);
  Acquired(mu);
  return timed_out;
}

// Notification: Notify() releases it, and a wait that sees it notified
// acquires it (the wait's lock-free fast path inside libabsl is invisible
// to TSan). HasBeenNotified() is inline in notification.h, so a thread that
// polls it instead of waiting gets no edge: our code waits.
void Notification::Notify() {
  static auto real = Real<void (*)(Notification*)>(
      GCVLA_ABSL_SYMBOL("12Notification6NotifyEv"));
  Releasing(this);
  real(this);
}

void Notification::WaitForNotification() const {
  static auto real = Real<void (*)(const Notification*)>(
      "_ZNK4absl7debian312Notification19WaitForNotificationEv");
  real(this);
  Acquired(this);
}

bool Notification::WaitForNotificationWithTimeout(Duration timeout) const {
  static auto real = Real<bool (*)(const Notification*, Duration)>(
      "_ZNK4absl7debian312Notification30WaitForNotificationWithTimeoutENS0_"
      "8DurationE");
  const bool notified = real(this, timeout);
  if (notified) Acquired(this);
  return notified;
}

bool Notification::WaitForNotificationWithDeadline(Time deadline) const {
  static auto real = Real<bool (*)(const Notification*, Time)>(
      "_ZNK4absl7debian312Notification31WaitForNotificationWithDeadlineENS0_"
      "4TimeE");
  const bool notified = real(this, deadline);
  if (notified) Acquired(this);
  return notified;
}

ABSL_NAMESPACE_END
}  // namespace absl

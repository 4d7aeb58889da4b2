// ModelMaintenance on its own, with a scripted reload: requests made while
// a reload runs share the next one (one reload, every waiter answered with
// its status), a requested reload retries FAILED versions and a poll does
// not, the reloads run on the maintenance thread, and requests before Start
// or after Stop are refused at once. Waits on conditions, never on time.
#include "server/model_maintenance.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace gcvla {
namespace {

using ::testing::ElementsAre;

constexpr absl::Duration kHangGuard = absl::Seconds(30);

// The reloads the maintenance thread ran and their answers, and a gate
// that holds reload number `hold` until released.
struct ScriptedReloads {
  absl::Mutex mu;
  std::vector<bool> retry_failed;  // per reload
  std::vector<std::thread::id> threads;
  std::vector<std::string> answers;  // per done, in order
  int unloads = 0;
  int hold = 0;
  bool released = false;

  absl::Status Reload(bool retry) {
    absl::MutexLock lock(&mu);
    retry_failed.push_back(retry);
    threads.push_back(std::this_thread::get_id());
    const int n = static_cast<int>(retry_failed.size());
    if (n == hold) {
      mu.AwaitWithTimeout(absl::Condition(&released), kHangGuard);
    }
    return absl::AbortedError("reload " + std::to_string(n));
  }
  ModelMaintenance::ReloadDone Done() {
    return [this](const absl::Status& s) {
      absl::MutexLock lock(&mu);
      answers.push_back(std::string(s.message()));
    };
  }
  // Until `condition` holds under mu (false after kHangGuard).
  bool Await(bool (*condition)(ScriptedReloads*)) {
    absl::MutexLock lock(&mu);
    return mu.AwaitWithTimeout(absl::Condition(condition, this), kHangGuard);
  }
};

TEST(ModelMaintenanceTest, RequestsDuringAReloadShareTheNextOne) {
  ScriptedReloads script;
  script.hold = 1;
  ModelMaintenance maintenance(
      absl::ZeroDuration(),
      [&script](bool retry) { return script.Reload(retry); },
      [&script](absl::Time) {
        absl::MutexLock lock(&script.mu);
        ++script.unloads;
      });
  maintenance.Start();
  maintenance.RequestReload(script.Done());
  ASSERT_TRUE(script.Await(
      [](ScriptedReloads* s) { return s->retry_failed.size() == 1; }));
  // Reload 1 is running: these three wait for the next one.
  for (int i = 0; i < 3; ++i) maintenance.RequestReload(script.Done());
  EXPECT_EQ(maintenance.pending_reloads(), 3u);
  {
    absl::MutexLock lock(&script.mu);
    script.released = true;
  }
  ASSERT_TRUE(
      script.Await([](ScriptedReloads* s) { return s->answers.size() == 4; }));
  // And after the next pass, nothing more runs: every waiter was served.
  ASSERT_TRUE(script.Await([](ScriptedReloads* s) { return s->unloads >= 3; }));
  const std::thread::id maintenance_thread = maintenance.thread_id();
  maintenance.Stop();
  EXPECT_THAT(script.answers,
              ElementsAre("reload 1", "reload 2", "reload 2", "reload 2"));
  EXPECT_THAT(script.retry_failed, ElementsAre(true, true));
  for (const std::thread::id& id : script.threads) {
    EXPECT_EQ(id, maintenance_thread);
  }
  EXPECT_NE(maintenance_thread, std::this_thread::get_id());
}

TEST(ModelMaintenanceTest, APollReloadsWithoutRetryingFailedVersions) {
  ScriptedReloads script;
  ModelMaintenance maintenance(
      absl::Nanoseconds(1),
      [&script](bool retry) { return script.Reload(retry); },
      [](absl::Time) {});
  maintenance.Start();
  ASSERT_TRUE(script.Await(
      [](ScriptedReloads* s) { return s->retry_failed.size() >= 2; }));
  maintenance.Stop();
  for (bool retry : script.retry_failed) EXPECT_FALSE(retry);
}

TEST(ModelMaintenanceTest, RequestsBeforeStartOrAfterStopAreRefusedAtOnce) {
  ScriptedReloads script;
  ModelMaintenance maintenance(
      absl::ZeroDuration(),
      [&script](bool retry) { return script.Reload(retry); },
      [](absl::Time) {});
  absl::Status before;
  maintenance.RequestReload([&before](const absl::Status& s) { before = s; });
  EXPECT_EQ(before.code(), absl::StatusCode::kUnavailable);
  maintenance.Start();
  maintenance.Stop();
  maintenance.Stop();  // idempotent
  absl::Status after;
  maintenance.RequestReload([&after](const absl::Status& s) { after = s; });
  EXPECT_EQ(after.code(), absl::StatusCode::kUnavailable);
  maintenance.Start();  // no-op after Stop
  EXPECT_EQ(maintenance.pending_reloads(), 0u);
  absl::MutexLock lock(&script.mu);
  EXPECT_TRUE(script.retry_failed.empty());
}

}  // namespace
}  // namespace gcvla

#include "server/model_maintenance.h"

#include <cstdio>
#include <utility>

namespace gcvla {
namespace {

constexpr absl::Duration kMaintenanceTick = absl::Milliseconds(250);

}  // namespace

ModelMaintenance::ModelMaintenance(absl::Duration poll_interval, Reload reload,
                                   UnloadRetired unload_retired)
    : poll_interval_(poll_interval),
      reload_(std::move(reload)),
      unload_retired_(std::move(unload_retired)) {}

ModelMaintenance::~ModelMaintenance() { Stop(); }

void ModelMaintenance::Start() {
  {
    absl::MutexLock lock(&mu_);
    if (stopped_ || started_) return;
    started_ = true;
  }
  thread_ = std::thread([this] { Run(); });
}

void ModelMaintenance::Run() {
  absl::Time next_poll = absl::Now() + poll_interval_;
  while (true) {
    std::vector<ReloadDone> waiters;
    {
      absl::MutexLock lock(&mu_);
      mu_.AwaitWithTimeout(absl::Condition(this, &ModelMaintenance::DueLocked),
                           kMaintenanceTick);
      if (stopped_) return;
      waiters.swap(waiters_);
    }
    const bool poll_due =
        poll_interval_ > absl::ZeroDuration() && absl::Now() >= next_poll;
    Step(std::move(waiters), poll_due);
    if (poll_due) next_poll = absl::Now() + poll_interval_;
  }
}

void ModelMaintenance::Step(std::vector<ReloadDone> waiters, bool poll_due) {
  if (!waiters.empty() || poll_due) {
    // One reload answers every request that arrived before it began; a
    // requested one retries FAILED versions, as ReloadModels promises.
    const absl::Status s = reload_(/*retry_failed=*/!waiters.empty());
    if (!s.ok() && waiters.empty()) {
      std::fprintf(stderr,
                   "gcvla_server: model repository poll failed: %s; serving "
                   "what is loaded\n",
                   s.ToString().c_str());
    }
    for (ReloadDone& done : waiters) done(s);
  }
  unload_retired_(absl::Now());
}

void ModelMaintenance::RequestReload(ReloadDone done) {
  {
    absl::MutexLock lock(&mu_);
    if (started_ && !stopped_) {
      waiters_.push_back(std::move(done));
      return;
    }
  }
  done(absl::UnavailableError(
      "ReloadModels: the model lifecycle is not running (the server is "
      "warming up or stopping); retry"));
}

size_t ModelMaintenance::pending_reloads() const {
  absl::ReaderMutexLock lock(&mu_);
  return waiters_.size();
}

void ModelMaintenance::Stop() {
  {
    absl::MutexLock lock(&mu_);
    if (stopped_) return;
    stopped_ = true;
  }
  if (thread_.joinable()) thread_.join();
  std::vector<ReloadDone> waiters;
  {
    absl::MutexLock lock(&mu_);
    waiters.swap(waiters_);
  }
  for (ReloadDone& done : waiters) {
    done(absl::UnavailableError("ReloadModels: the server is stopping"));
  }
}

}  // namespace gcvla

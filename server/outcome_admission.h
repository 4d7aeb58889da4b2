// OutcomeAdmission: the rate bound on ReportOutcome. Each tenant gets a
// token bucket of `per_tenant_per_second` reports a second with a burst of
// `burst` (a second's worth by default); a report beyond it is
// RESOURCE_EXHAUSTED before anything is queued, so a flood of reports costs
// neither memory nor rollout-log room of others. Tenants are names from the
// token file (or "default"); at most max_tenants buckets are kept, the ones
// after share one. Time comes from the caller, so tests drive it.
// Thread-safe.
#ifndef GCVLA_SERVER_OUTCOME_ADMISSION_H_
#define GCVLA_SERVER_OUTCOME_ADMISSION_H_

#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace gcvla {

class OutcomeAdmission {
 public:
  struct Options {
    // Reports a second each tenant may make, sustained; > 0.
    double per_tenant_per_second = 50;
    // Reports a tenant may make at once after a quiet spell; 0: one
    // second's worth (per_tenant_per_second, at least 1).
    double burst = 0;
    int max_tenants = 1024;

    // INVALID_ARGUMENT naming the field, quoting the value.
    absl::Status Validate() const;
  };

  explicit OutcomeAdmission(const Options& options);

  // OK and one report spent, or RESOURCE_EXHAUSTED naming the bound.
  absl::Status Admit(absl::string_view tenant, absl::Time now);

 private:
  struct Bucket {
    double tokens = 0;
    absl::Time refilled = absl::InfinitePast();
  };

  const Options options_;
  const double burst_;
  absl::Mutex mu_;
  absl::flat_hash_map<std::string, Bucket> buckets_ ABSL_GUARDED_BY(mu_);
  Bucket shared_ ABSL_GUARDED_BY(mu_);
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_OUTCOME_ADMISSION_H_

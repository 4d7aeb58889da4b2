#include "server/outcome_admission.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace gcvla {

absl::Status OutcomeAdmission::Options::Validate() const {
  if (!std::isfinite(per_tenant_per_second) || per_tenant_per_second <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("--report_outcomes_per_second_per_tenant must be a "
                     "finite number > 0, got ",
                     per_tenant_per_second));
  }
  if (!std::isfinite(burst) || burst < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "OutcomeAdmission burst must be finite and >= 0, got ", burst));
  }
  if (max_tenants < 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "OutcomeAdmission max_tenants must be at least 1, got ", max_tenants));
  }
  return absl::OkStatus();
}

OutcomeAdmission::OutcomeAdmission(const Options& options)
    : options_(options),
      burst_(options.burst > 0 ? options.burst
                               : std::max(1.0, options.per_tenant_per_second)) {
}

absl::Status OutcomeAdmission::Admit(absl::string_view tenant, absl::Time now) {
  absl::MutexLock lock(&mu_);
  Bucket* bucket = &shared_;
  if (auto it = buckets_.find(tenant); it != buckets_.end()) {
    bucket = &it->second;
  } else if (buckets_.size() < static_cast<size_t>(options_.max_tenants)) {
    bucket = &buckets_[tenant];
  }
  if (bucket->refilled == absl::InfinitePast()) {
    bucket->tokens = burst_;
  } else if (now > bucket->refilled) {
    bucket->tokens = std::min(
        burst_, bucket->tokens + absl::ToDoubleSeconds(now - bucket->refilled) *
                                     options_.per_tenant_per_second);
  }
  bucket->refilled = std::max(now, bucket->refilled);
  if (bucket->tokens < 1) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "ReportOutcome: more than %g reports a second from this tenant "
        "(--report_outcomes_per_second_per_tenant); retry later",
        options_.per_tenant_per_second));
  }
  bucket->tokens -= 1;
  return absl::OkStatus();
}

}  // namespace gcvla

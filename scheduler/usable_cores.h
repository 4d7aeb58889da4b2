#ifndef GCVLA_SCHEDULER_USABLE_CORES_H_
#define GCVLA_SCHEDULER_USABLE_CORES_H_

#include <optional>
#include <string>

#include "absl/strings/string_view.h"

namespace gcvla {

// How many cores this process may run on at once: the CPUs of its affinity
// mask, capped by its cgroup's CPU quota (cgroup v2 `cpu.max`, else v1
// `cpu.cfs_quota_us` / `cpu.cfs_period_us`), rounded up; at least 1. The
// shared scheduler's default worker count.
int UsableCores();

// UsableCores() from what it reads, for tests: `affinity_cpus` (< 1: not
// known, the hardware count is used); `cpu_max` the text of cgroup v2's
// cpu.max ("max 100000", "150000 100000") or nullopt; `cfs_quota_us` and
// `cfs_period_us` those of cgroup v1 or nullopt. Text that does not parse is
// ignored (no quota).
int UsableCoresFrom(int affinity_cpus, std::optional<std::string> cpu_max,
                    std::optional<std::string> cfs_quota_us,
                    std::optional<std::string> cfs_period_us);

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_USABLE_CORES_H_

#include "scheduler/usable_cores.h"

#include <sched.h>

#include <algorithm>
#include <cstdint>
#include <fstream>
#include <thread>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace gcvla {
namespace {

std::optional<std::string> ReadSmallFile(const char* path) {
  std::ifstream in(path);
  if (!in) return std::nullopt;
  std::string text;
  std::getline(in, text);
  return text;
}

// Cores a quota allows, rounded up; nullopt when there is none or it does
// not parse.
std::optional<int> QuotaCores(absl::string_view quota,
                              absl::string_view period) {
  int64_t q = 0, p = 0;
  if (!absl::SimpleAtoi(absl::StripAsciiWhitespace(quota), &q) ||
      !absl::SimpleAtoi(absl::StripAsciiWhitespace(period), &p) || q <= 0 ||
      p <= 0) {
    return std::nullopt;
  }
  return static_cast<int>((q + p - 1) / p);
}

}  // namespace

int UsableCoresFrom(int affinity_cpus, std::optional<std::string> cpu_max,
                    std::optional<std::string> cfs_quota_us,
                    std::optional<std::string> cfs_period_us) {
  int cores = affinity_cpus;
  if (cores < 1) cores = static_cast<int>(std::thread::hardware_concurrency());
  std::optional<int> quota;
  if (cpu_max.has_value()) {
    std::vector<absl::string_view> parts = absl::StrSplit(
        absl::StripAsciiWhitespace(*cpu_max), ' ', absl::SkipEmpty());
    if (parts.size() == 2) quota = QuotaCores(parts[0], parts[1]);
  } else if (cfs_quota_us.has_value() && cfs_period_us.has_value()) {
    quota = QuotaCores(*cfs_quota_us, *cfs_period_us);
  }
  if (quota.has_value()) cores = std::min(cores, *quota);
  return std::max(1, cores);
}

int UsableCores() {
  int affinity = 0;
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) affinity = CPU_COUNT(&set);
  return UsableCoresFrom(affinity, ReadSmallFile("/sys/fs/cgroup/cpu.max"),
                         ReadSmallFile("/sys/fs/cgroup/cpu/cpu.cfs_quota_us"),
                         ReadSmallFile("/sys/fs/cgroup/cpu/cpu.cfs_period_us"));
}

}  // namespace gcvla

// The model repository on disk (gcvla_server --model_repository DIR):
//   DIR/<name>/<version>/        a model package (config.json, ...)
//   DIR/<name>/version_policy    optional, one line: which versions to serve
//   DIR/<name>/batching.json     optional: the model's batching settings
//                                and precision
// Names are 1..64 of [A-Za-z0-9_.-] and do not start with '.'; versions are
// decimal integers >= 1 without leading zeros. Anything else in DIR or in a
// model's directory (a `.v3.partial` being copied, a README) is skipped, so
// a new version is published by writing it under a skipped name and
// renaming it into place. ScanRepository only lists; it reads no package.
// Stateless and thread-safe.
#ifndef GCVLA_SERVER_MODEL_REPOSITORY_H_
#define GCVLA_SERVER_MODEL_REPOSITORY_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

// Which of a model's versions are served: the newest N, all of them, or
// the listed ones (those present).
struct VersionPolicy {
  enum class Kind { kLatest, kAll, kSpecific };
  Kind kind = Kind::kLatest;
  int latest = 1;                 // kLatest: N >= 1
  std::vector<int64_t> versions;  // kSpecific: ascending, distinct, >= 1

  // "latest:N", "all" or "specific:V[,V...]"; INVALID_ARGUMENT quoting the
  // text and naming `field` otherwise.
  static absl::StatusOr<VersionPolicy> Parse(absl::string_view text,
                                             absl::string_view field);
  std::string ToString() const;
  // The versions of `available` this policy serves, ascending.
  std::vector<int64_t> Select(const std::vector<int64_t>& available) const;
};

struct RepositoryVersion {
  std::string path;  // DIR/<name>/<version>
  // Changes when any file directly in the version's directory changes
  // (names, sizes, modification times): a version that failed to load is
  // tried again only once its files change (or on ReloadModels); the
  // model's batching.json counts as one of its files.
  std::string signature;
  // DIR/<name>/batching.json when the model has one (server/model_batching.h),
  // else empty.
  std::string batching_file;
};

struct RepositoryModel {
  std::string name;
  VersionPolicy policy;
  std::map<int64_t, RepositoryVersion> versions;  // every version present
};

// The most bytes of a version's FAILED reason kept (ListModels, the log):
// a message may quote file contents.
inline constexpr size_t kMaxReasonBytes = 512;
// `reason` with control bytes shown as '?', cut to kMaxReasonBytes (at a
// UTF-8 boundary) with "...[+N bytes]" saying how much was left out.
std::string BoundedReason(absl::string_view reason);

// The most bytes of a version_policy file.
inline constexpr uint64_t kMaxVersionPolicyBytes = 4096;

// True for a name ScanRepository accepts as a model name.
bool IsValidModelName(absl::string_view name);

// Every model in `dir`, by name; `default_policy` for those without a
// version_policy file. NOT_FOUND when `dir` is not a readable directory;
// an error naming the file for a version_policy that cannot be read (not
// a regular file inside `dir`, over kMaxVersionPolicyBytes) or is bad.
absl::StatusOr<std::vector<RepositoryModel>> ScanRepository(
    const std::string& dir, const VersionPolicy& default_policy);

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_REPOSITORY_H_

#include "server/model_repository.h"

#include <algorithm>
#include <filesystem>
#include <system_error>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "models/package/contained_file.h"
#include "server/model_batching.h"

namespace gcvla {
namespace {

namespace fs = std::filesystem;

constexpr char kVersionPolicyFile[] = "version_policy";
constexpr size_t kMaxModelNameBytes = 64;

// A version directory's name: decimal, >= 1, no leading zero, fits int64.
bool ParseVersion(absl::string_view text, int64_t* version) {
  if (text.empty() || text.size() > 18 || text[0] == '0') return false;
  for (char c : text) {
    if (!absl::ascii_isdigit(static_cast<unsigned char>(c))) return false;
  }
  return absl::SimpleAtoi(text, version);
}

absl::Status BadPolicy(absl::string_view field, absl::string_view text,
                       absl::string_view why) {
  return absl::InvalidArgumentError(
      absl::StrCat(field, ": \"", text, "\" ", why,
                   "; expected latest:N, all or specific:V[,V...]"));
}

// "name:size:mtime" of one file (size 0 unless a regular file).
std::string FileSignature(const fs::path& file) {
  std::error_code ec;
  const fs::directory_entry entry(file, ec);
  std::error_code entry_ec;
  const auto size = entry.is_regular_file(entry_ec) ? entry.file_size(entry_ec)
                                                    : uintmax_t{0};
  const auto mtime = entry.last_write_time(entry_ec);
  return absl::StrCat(";", file.filename().string(), ":", size, ":",
                      mtime.time_since_epoch().count());
}

std::string SignatureOf(const fs::path& dir) {
  std::vector<std::string> parts;
  std::error_code ec;
  for (const fs::directory_entry& entry : fs::directory_iterator(dir, ec)) {
    std::error_code entry_ec;
    const auto size = entry.is_regular_file(entry_ec)
                          ? entry.file_size(entry_ec)
                          : uintmax_t{0};
    const auto mtime = entry.last_write_time(entry_ec);
    parts.push_back(absl::StrCat(entry.path().filename().string(), ":", size,
                                 ":", mtime.time_since_epoch().count()));
  }
  std::sort(parts.begin(), parts.end());
  return absl::StrJoin(parts, ";");
}

// Opened inside the repository, a regular file, bounded: a FIFO or a
// symlink to /dev/zero fails this scan instead of blocking or filling it.
absl::StatusOr<VersionPolicy> ReadPolicyFile(const fs::path& path,
                                             const std::string& root) {
  absl::StatusOr<std::string> text = ReadContainedFile(
      path.string(), root, kMaxVersionPolicyBytes, path.string());
  if (!text.ok()) return text.status();
  return VersionPolicy::Parse(absl::StripAsciiWhitespace(*text), path.string());
}

}  // namespace

absl::StatusOr<VersionPolicy> VersionPolicy::Parse(absl::string_view text,
                                                   absl::string_view field) {
  VersionPolicy policy;
  if (text == "all") {
    policy.kind = Kind::kAll;
    return policy;
  }
  const std::pair<absl::string_view, absl::string_view> kind_arg =
      absl::StrSplit(text, absl::MaxSplits(':', 1));
  if (kind_arg.first == "latest") {
    policy.kind = Kind::kLatest;
    if (!absl::SimpleAtoi(kind_arg.second, &policy.latest) ||
        policy.latest < 1) {
      return BadPolicy(field, text, "needs a count N >= 1");
    }
    return policy;
  }
  if (kind_arg.first == "specific") {
    policy.kind = Kind::kSpecific;
    for (absl::string_view v : absl::StrSplit(kind_arg.second, ',')) {
      int64_t version = 0;
      if (!ParseVersion(absl::StripAsciiWhitespace(v), &version)) {
        return BadPolicy(
            field, text,
            absl::StrCat("has \"", v, "\", which is not a version >= 1"));
      }
      policy.versions.push_back(version);
    }
    // "specific" alone splits into no version at all (its argument is a
    // null view): a policy that serves nothing is a typo, not a choice.
    if (policy.versions.empty()) {
      return BadPolicy(field, text, "lists no version");
    }
    std::sort(policy.versions.begin(), policy.versions.end());
    policy.versions.erase(
        std::unique(policy.versions.begin(), policy.versions.end()),
        policy.versions.end());
    return policy;
  }
  return BadPolicy(field, text, "is not a version policy");
}

std::string VersionPolicy::ToString() const {
  switch (kind) {
    case Kind::kLatest:
      return absl::StrCat("latest:", latest);
    case Kind::kAll:
      return "all";
    case Kind::kSpecific:
      return absl::StrCat("specific:", absl::StrJoin(versions, ","));
  }
  return "";
}

std::vector<int64_t> VersionPolicy::Select(
    const std::vector<int64_t>& available) const {
  std::vector<int64_t> sorted = available;
  std::sort(sorted.begin(), sorted.end());
  switch (kind) {
    case Kind::kAll:
      return sorted;
    case Kind::kLatest:
      if (sorted.size() > size_t(latest)) {
        sorted.erase(sorted.begin(), sorted.end() - latest);
      }
      return sorted;
    case Kind::kSpecific: {
      std::vector<int64_t> selected;
      std::set_intersection(sorted.begin(), sorted.end(), versions.begin(),
                            versions.end(), std::back_inserter(selected));
      return selected;
    }
  }
  return {};
}

std::string BoundedReason(absl::string_view reason) {
  size_t keep = std::min(reason.size(), kMaxReasonBytes);
  // Back off to the start of a UTF-8 sequence, so the cut splits none.
  while (keep < reason.size() && keep > 0 &&
         (static_cast<unsigned char>(reason[keep]) & 0xC0) == 0x80) {
    --keep;
  }
  std::string out(reason.substr(0, keep));
  for (char& c : out) {
    const unsigned char u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7f) c = '?';
  }
  if (keep < reason.size()) {
    absl::StrAppend(&out, "...[+", reason.size() - keep, " bytes]");
  }
  return out;
}

bool IsValidModelName(absl::string_view name) {
  if (name.empty() || name.size() > kMaxModelNameBytes || name[0] == '.') {
    return false;
  }
  return std::all_of(name.begin(), name.end(), [](char c) {
    return absl::ascii_isalnum(static_cast<unsigned char>(c)) || c == '_' ||
           c == '.' || c == '-';
  });
}

absl::StatusOr<std::vector<RepositoryModel>> ScanRepository(
    const std::string& dir, const VersionPolicy& default_policy) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    return absl::NotFoundError(
        absl::StrCat("model_repository: ", dir, " is not a directory"));
  }
  std::vector<RepositoryModel> models;
  for (const fs::directory_entry& model_dir : fs::directory_iterator(dir, ec)) {
    const std::string name = model_dir.path().filename().string();
    std::error_code dir_ec;
    if (!IsValidModelName(name) || !model_dir.is_directory(dir_ec)) continue;
    RepositoryModel model;
    model.name = name;
    model.policy = default_policy;
    const fs::path policy_file = model_dir.path() / kVersionPolicyFile;
    if (fs::exists(fs::symlink_status(policy_file, dir_ec))) {
      absl::StatusOr<VersionPolicy> policy = ReadPolicyFile(policy_file, dir);
      if (!policy.ok()) return policy.status();
      model.policy = *std::move(policy);
    }
    const fs::path batching_file = model_dir.path() / kModelBatchingFile;
    std::string batching_signature;
    if (fs::exists(fs::symlink_status(batching_file, dir_ec))) {
      batching_signature = FileSignature(batching_file);
    }
    for (const fs::directory_entry& version_dir :
         fs::directory_iterator(model_dir.path(), dir_ec)) {
      int64_t version = 0;
      std::error_code version_ec;
      if (!ParseVersion(version_dir.path().filename().string(), &version) ||
          !version_dir.is_directory(version_ec)) {
        continue;
      }
      model.versions[version] = {
          version_dir.path().string(),
          SignatureOf(version_dir.path()) + batching_signature,
          batching_signature.empty() ? "" : batching_file.string()};
    }
    models.push_back(std::move(model));
  }
  if (ec) {
    return absl::NotFoundError(absl::StrCat(
        "model_repository: ", dir, " cannot be listed: ", ec.message()));
  }
  std::sort(models.begin(), models.end(),
            [](const RepositoryModel& a, const RepositoryModel& b) {
              return a.name < b.name;
            });
  return models;
}

}  // namespace gcvla

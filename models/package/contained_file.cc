#include "models/package/contained_file.h"

#include <fcntl.h>
#include <limits.h>
#include <stdlib.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

const char* KindOf(mode_t mode) {
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISSOCK(mode)) return "a socket";
  if (S_ISDIR(mode)) return "a directory";
  return "not a plain file";
}

// What `fd` (opened with O_PATH) really is: the kernel's own name for it,
// so a path swapped after the open cannot change the answer.
std::string RealPathOf(int fd, const std::string& path) {
  char link[64];
  snprintf(link, sizeof(link), "/proc/self/fd/%d", fd);
  char real[PATH_MAX];
  const ssize_t n = readlink(link, real, sizeof(real) - 1);
  if (n > 0) return std::string(real, n);
  // No /proc: resolve the name instead (the inode is compared on reopen).
  char* resolved = realpath(path.c_str(), nullptr);
  if (resolved == nullptr) return "";
  std::string out = resolved;
  free(resolved);
  return out;
}

bool IsInside(const std::string& real, const std::string& root_real) {
  if (root_real == "/") return true;
  return real == root_real || absl::StartsWith(real, root_real + "/");
}

}  // namespace

ContainedFile::ContainedFile(int fd, uint64_t size_bytes, std::string path,
                             std::string label)
    : fd_(fd),
      size_bytes_(size_bytes),
      path_(std::move(path)),
      label_(std::move(label)) {}

ContainedFile::ContainedFile(ContainedFile&& other) noexcept
    : fd_(std::exchange(other.fd_, -1)),
      size_bytes_(other.size_bytes_),
      path_(std::move(other.path_)),
      label_(std::move(other.label_)) {}

ContainedFile::~ContainedFile() {
  if (fd_ >= 0) close(fd_);
}

absl::StatusOr<ContainedFile> ContainedFile::Open(const std::string& path,
                                                  const std::string& root,
                                                  absl::string_view label) {
  char* root_resolved = realpath(root.c_str(), nullptr);
  if (root_resolved == nullptr) {
    return absl::NotFoundError(absl::StrCat(label, ": cannot resolve ", root,
                                            ": ", std::strerror(errno)));
  }
  const std::string root_real = root_resolved;
  free(root_resolved);
  // O_PATH opens nothing for reading: a FIFO does not block, a device is
  // not touched, until the checks below have passed.
  const int where = open(path.c_str(), O_PATH | O_CLOEXEC);
  if (where < 0) {
    return absl::NotFoundError(absl::StrCat(label, ": cannot read ", path, ": ",
                                            std::strerror(errno)));
  }
  const std::string real = RealPathOf(where, path);
  struct stat what = {};
  const bool stat_ok = fstat(where, &what) == 0;
  close(where);
  if (real.empty() || !IsInside(real, root_real)) {
    return absl::FailedPreconditionError(absl::StrCat(
        label, ": ", path, " resolves to ",
        real.empty() ? "an unknown path" : real, ", outside ", root_real));
  }
  if (!stat_ok || !S_ISREG(what.st_mode)) {
    return absl::FailedPreconditionError(absl::StrCat(
        label, ": ", path, " is ", stat_ok ? KindOf(what.st_mode) : "unknown",
        ", not a regular file"));
  }
  const int fd = open(
      real.c_str(), O_RDONLY | O_NOFOLLOW | O_NONBLOCK | O_NOCTTY | O_CLOEXEC);
  struct stat opened = {};
  if (fd < 0 || fstat(fd, &opened) != 0 || opened.st_dev != what.st_dev ||
      opened.st_ino != what.st_ino) {
    if (fd >= 0) close(fd);
    return absl::FailedPreconditionError(
        absl::StrCat(label, ": ", path, " changed while it was opened"));
  }
  return ContainedFile(fd, static_cast<uint64_t>(opened.st_size), path,
                       std::string(label));
}

absl::StatusOr<std::string> ContainedFile::Read(uint64_t max_bytes) {
  if (size_bytes_ > max_bytes) {
    return absl::InvalidArgumentError(
        absl::StrCat(label_, ": ", path_, " holds ", size_bytes_,
                     " bytes, more than the ", max_bytes, " allowed"));
  }
  std::string bytes(size_bytes_, '\0');
  uint64_t got = 0;
  while (got < size_bytes_) {
    const ssize_t n = pread(fd_, bytes.data() + got, size_bytes_ - got, got);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      return absl::DataLossError(absl::StrCat(label_, ": read error on ", path_,
                                              ": ", std::strerror(errno)));
    }
    if (n == 0) break;
    got += static_cast<uint64_t>(n);
  }
  char extra;
  if (got != size_bytes_ || pread(fd_, &extra, 1, got) != 0) {
    return absl::DataLossError(
        absl::StrCat(label_, ": ", path_, " changed size while it was read (",
                     size_bytes_, " bytes when opened)"));
  }
  return bytes;
}

absl::StatusOr<std::string> ReadContainedFile(const std::string& path,
                                              const std::string& root,
                                              uint64_t max_bytes,
                                              absl::string_view label) {
  absl::StatusOr<ContainedFile> file = ContainedFile::Open(path, root, label);
  if (!file.ok()) return file.status();
  return file->Read(max_bytes);
}

}  // namespace gcvla

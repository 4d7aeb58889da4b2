// ReadFileToString: a whole small file (a certificate, a key, a token file)
// as bytes, for the start-up readers of server/; ReadSecretFile: the same
// for a file that holds a secret (bearer tokens, state keys, a TLS private
// key), refused unless only its owner and the server's own group may read
// it. Stateless; any thread.
#ifndef GCVLA_SERVER_READ_FILE_H_
#define GCVLA_SERVER_READ_FILE_H_

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"

namespace gcvla {

// NOT_FOUND "<path>: cannot read (<why>)" when it cannot be opened or read.
inline absl::StatusOr<std::string> ReadFileToString(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    return absl::NotFoundError(
        absl::StrCat(path, ": cannot read (", std::strerror(errno), ")"));
  }
  std::ostringstream bytes;
  bytes << in.rdbuf();
  if (in.bad()) {
    return absl::NotFoundError(absl::StrCat(path, ": read error"));
  }
  return bytes.str();
}

// PERMISSION_DENIED naming the path and its mode when every user may read
// `info`'s file, or a group other than the server's own (its effective
// gid: the group a Kubernetes Secret mounted with fsGroup = runAsGroup
// gets). `holds` says what a reader would learn ("bearer tokens").
inline absl::Status CheckSecretFileMode(const std::string& path,
                                        const struct stat& info,
                                        absl::string_view holds) {
  const unsigned mode = info.st_mode & 07777;
  if ((info.st_mode & S_IROTH) != 0) {
    return absl::PermissionDeniedError(absl::StrFormat(
        "%s: every user may read it (mode %04o), and it holds %s; chmod 600 "
        "it (or 640 with the server's own group)",
        path, mode, holds));
  }
  if ((info.st_mode & S_IRGRP) != 0 && info.st_gid != getegid()) {
    return absl::PermissionDeniedError(absl::StrFormat(
        "%s: group %d may read it (mode %04o), and it holds %s; chmod 600 it, "
        "or give it the server's own group (gid %d)",
        path, static_cast<int>(info.st_gid), mode, holds,
        static_cast<int>(getegid())));
  }
  return absl::OkStatus();
}

// The file, checked with CheckSecretFileMode on the descriptor it is read
// from (so the check and the read see the same file).
inline absl::StatusOr<std::string> ReadSecretFile(const std::string& path,
                                                  absl::string_view holds) {
  const int fd = open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NOCTTY);
  if (fd < 0) {
    return absl::NotFoundError(
        absl::StrCat(path, ": cannot read (", std::strerror(errno), ")"));
  }
  struct stat info = {};
  absl::Status checked =
      fstat(fd, &info) != 0
          ? absl::NotFoundError(absl::StrCat(path, ": cannot stat"))
          : (!S_ISREG(info.st_mode)
                 ? absl::FailedPreconditionError(
                       absl::StrCat(path, ": not a regular file"))
                 : CheckSecretFileMode(path, info, holds));
  std::string bytes;
  char buffer[4096];
  for (ssize_t n = 0; checked.ok() && (n = read(fd, buffer, sizeof(buffer)));) {
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 || bytes.size() > (1 << 20)) {
      checked = absl::NotFoundError(
          absl::StrCat(path, n < 0 ? ": read error" : ": larger than 1 MiB"));
      break;
    }
    bytes.append(buffer, n);
  }
  close(fd);
  if (!checked.ok()) return checked;
  return bytes;
}

}  // namespace gcvla

#endif  // GCVLA_SERVER_READ_FILE_H_

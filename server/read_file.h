// ReadFileToString: a whole small file (a certificate, a key, a token file)
// as bytes, for the start-up readers of server/. Stateless; any thread.
#ifndef GCVLA_SERVER_READ_FILE_H_
#define GCVLA_SERVER_READ_FILE_H_

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"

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

}  // namespace gcvla

#endif  // GCVLA_SERVER_READ_FILE_H_

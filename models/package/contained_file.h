// ContainedFile: one file of a model package or repository, opened so that
// what a hostile or careless writer put there cannot hang or exhaust the
// reader: the path (symlinks followed) must resolve inside `root`, name a
// regular file (a FIFO, device, socket or directory is refused before it
// is opened for reading, so nothing blocks), and is read only up to a bound
// given by the caller, who sees the size first. Owns one descriptor; one
// thread at a time.
#ifndef GCVLA_MODELS_PACKAGE_CONTAINED_FILE_H_
#define GCVLA_MODELS_PACKAGE_CONTAINED_FILE_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

class ContainedFile {
 public:
  // Opens `path`. Messages start with `label` and name the path:
  // NOT_FOUND when it cannot be opened, FAILED_PRECONDITION when it
  // resolves outside `root` ("... resolves to /dev/zero, outside /repo") or
  // is not a regular file ("... is a FIFO, not a regular file").
  static absl::StatusOr<ContainedFile> Open(const std::string& path,
                                            const std::string& root,
                                            absl::string_view label);
  ContainedFile(ContainedFile&& other) noexcept;
  ContainedFile& operator=(ContainedFile&& other) = delete;
  ContainedFile(const ContainedFile&) = delete;
  ~ContainedFile();

  // The size when opened.
  uint64_t size_bytes() const { return size_bytes_; }
  // The whole file, if it holds at most `max_bytes` (INVALID_ARGUMENT
  // naming the bound otherwise, before any byte is read; DATA_LOSS if it
  // changed size while being read).
  absl::StatusOr<std::string> Read(uint64_t max_bytes);

 private:
  ContainedFile(int fd, uint64_t size_bytes, std::string path,
                std::string label);

  int fd_ = -1;
  uint64_t size_bytes_ = 0;
  std::string path_;
  std::string label_;
};

// Open(path, root, label) then Read(max_bytes).
absl::StatusOr<std::string> ReadContainedFile(const std::string& path,
                                              const std::string& root,
                                              uint64_t max_bytes,
                                              absl::string_view label);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PACKAGE_CONTAINED_FILE_H_

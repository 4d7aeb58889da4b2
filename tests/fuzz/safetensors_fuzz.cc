// model.safetensors bytes -> ParseSafetensors (header JSON and layout). An
// accepted file's every tensor lies inside the file: reading all of its
// bytes (RawData, and F32 for F32 tensors) stays in bounds, which ASan
// checks, and its byte length is numel x the dtype's size.
#include <cstddef>
#include <cstdint>
#include <string>

#include "models/package/safetensors.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::string bytes(reinterpret_cast<const char*>(data), size);
  const absl::StatusOr<gcvla::SafetensorsFile> file =
      gcvla::ParseSafetensors(std::move(bytes), "model.safetensors");
  if (!file.ok()) {
    gcvla::fuzz::CheckRefusal(file.status(), "model.safetensors: ");
    return 0;
  }
  uint64_t checksum = 0;
  for (const gcvla::TensorEntry& entry : file->entries()) {
    FUZZ_CHECK(entry.begin <= entry.end && entry.end <= size,
               "%s: [%llu, %llu) outside a %zu-byte file", entry.name.c_str(),
               static_cast<unsigned long long>(entry.begin),
               static_cast<unsigned long long>(entry.end), size);
    const absl::string_view raw = file->RawData(entry);
    FUZZ_CHECK(raw.size() == entry.end - entry.begin, "%s: %zu raw bytes",
               entry.name.c_str(), raw.size());
    for (char c : raw) checksum += static_cast<uint8_t>(c);
    if (entry.dtype == "F32") {
      const absl::Span<const float> values = file->F32(entry);
      FUZZ_CHECK(values.size() * sizeof(float) == raw.size(),
                 "%s: %zu floats for %zu bytes", entry.name.c_str(),
                 values.size(), raw.size());
      for (float v : values) checksum += static_cast<uint64_t>(v != v);
    }
  }
  // Keeps the reads above from being optimized away.
  volatile uint64_t sink = checksum;
  (void)sink;
  return 0;
}

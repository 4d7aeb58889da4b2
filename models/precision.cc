#include "models/precision.h"

#include "absl/strings/str_cat.h"

namespace gcvla {

absl::string_view PrecisionName(Precision precision) {
  return precision == Precision::kBf16 ? "bf16" : "fp32";
}

absl::StatusOr<Precision> ParsePrecision(absl::string_view text) {
  if (text == "fp32") return Precision::kFp32;
  if (text == "bf16") return Precision::kBf16;
  return absl::InvalidArgumentError(absl::StrCat(
      "precision \"", text, "\" is not one of \"fp32\", \"bf16\""));
}

}  // namespace gcvla

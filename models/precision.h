// Precision: what a loaded model holds its matmul weights in and runs its
// matmuls in (docs/MODELS.md "Precision" has the exact split). kFp32 is the
// reference path; kBf16 keeps the Linear weights of the VLM, the geometry
// reader and the action expert in bfloat16 and multiplies in bfloat16 with
// fp32 accumulation, everything else fp32. Plain enum; no state.
#ifndef GCVLA_MODELS_PRECISION_H_
#define GCVLA_MODELS_PRECISION_H_

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

enum class Precision { kFp32, kBf16 };

// "fp32" / "bf16": the spelling of --precision, ModelInfo.precision and the
// `precision` label of gcvla_model_info.
absl::string_view PrecisionName(Precision precision);

// The inverse of PrecisionName; INVALID_ARGUMENT quoting `text` otherwise.
absl::StatusOr<Precision> ParsePrecision(absl::string_view text);

}  // namespace gcvla

#endif  // GCVLA_MODELS_PRECISION_H_

// CheckModelOutput: the last check before a row's answer reaches a robot.
// Every float the response carries must be finite, the router probability
// in [0, 1] and the GCRF correction within its bound epsilon; a row that
// fails is answered INTERNAL, never OK. Stateless; safe from any thread.
#ifndef GCVLA_SERVER_OUTPUT_CHECK_H_
#define GCVLA_SERVER_OUTPUT_CHECK_H_

#include "absl/status/status.h"
#include "models/act_types.h"
#include "models/model_config.h"

namespace gcvla {

// Which part of an ActResult broke the contract, for the metric's label.
enum class OutputPart : int { kActions = 0, kGcrf = 1, kHFlow = 2, kGc = 3 };
inline constexpr int kNumOutputParts = 4;
const char* OutputPartName(OutputPart part);  // "actions", "gcrf", ...

struct OutputCheck {
  absl::Status status;  // OK, or INTERNAL naming what was wrong
  OutputPart part = OutputPart::kActions;  // meaningful when !status.ok()
};

OutputCheck CheckModelOutput(const ActResult& result,
                             const ModelConfig& config);

}  // namespace gcvla

#endif  // GCVLA_SERVER_OUTPUT_CHECK_H_

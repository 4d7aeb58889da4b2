#include "server/output_check.h"

#include <cmath>
#include <vector>

#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

// Index of the first non-finite value, or -1.
int64_t FirstNonFinite(const std::vector<float>& values) {
  for (size_t i = 0; i < values.size(); ++i) {
    if (!std::isfinite(values[i])) return static_cast<int64_t>(i);
  }
  return -1;
}

OutputCheck Refuse(OutputPart part, absl::string_view what) {
  return {
      absl::InternalError(absl::StrCat(
          "model produced ", what, " for this request; it is not answered")),
      part};
}

}  // namespace

const char* OutputPartName(OutputPart part) {
  switch (part) {
    case OutputPart::kActions:
      return "actions";
    case OutputPart::kGcrf:
      return "gcrf";
    case OutputPart::kHFlow:
      return "h_flow";
    case OutputPart::kGc:
      return "gc";
  }
  return "unknown";
}

OutputCheck CheckModelOutput(const ActResult& result,
                             const ModelConfig& config) {
  if (const int64_t i = FirstNonFinite(result.action_chunk); i >= 0) {
    return Refuse(OutputPart::kActions,
                  absl::StrCat("non-finite actions (", result.action_chunk[i],
                               " at index ", i, ")"));
  }
  for (const auto& [name, value] :
       {std::pair<const char*, float>{"Q(c, mu)", result.q_mu},
        {"Q(c, 0)", result.q_zero},
        {"router probability", result.router_probability},
        {"correction norm", result.correction_inf_norm}}) {
    if (!std::isfinite(value)) {
      return Refuse(OutputPart::kGcrf,
                    absl::StrCat("a non-finite ", name, " (", value, ")"));
    }
  }
  if (result.router_probability < 0.f || result.router_probability > 1.f) {
    return Refuse(OutputPart::kGcrf,
                  absl::StrCat("a router probability of ",
                               result.router_probability, ", outside [0, 1]"));
  }
  // ||d||_inf <= epsilon by construction (tanh); allow float rounding.
  const double bound = config.residual_scale_epsilon * (1.0 + 1e-5);
  if (result.correction_inf_norm > bound) {
    return Refuse(
        OutputPart::kGcrf,
        absl::StrCat("a correction of norm ", result.correction_inf_norm,
                     ", above residual_scale_epsilon ",
                     config.residual_scale_epsilon));
  }
  if (const int64_t i = FirstNonFinite(result.next_history.h_flow); i >= 0) {
    return Refuse(
        OutputPart::kHFlow,
        absl::StrCat("a non-finite next h_flow (",
                     result.next_history.h_flow[i], " at index ", i, ")"));
  }
  // The state's other part: the next step's RTC target.
  if (const int64_t i = FirstNonFinite(result.next_history.previous_chunk);
      i >= 0) {
    return Refuse(OutputPart::kHFlow,
                  absl::StrCat("a non-finite previous chunk for the next "
                               "state (",
                               result.next_history.previous_chunk[i],
                               " at index ", i, ")"));
  }
  for (const std::vector<float>* values :
       {&result.gc_confidence, &result.gc_magnitude}) {
    if (const int64_t i = FirstNonFinite(*values); i >= 0) {
      return Refuse(OutputPart::kGc,
                    absl::StrCat("non-finite GC diagnostics (", (*values)[i],
                                 " at slot ", i, ")"));
    }
  }
  return {absl::OkStatus(), OutputPart::kActions};
}

}  // namespace gcvla

// The Prometheus text exposition format, version 0.0.4: `# HELP` and
// `# TYPE` per family, one line per sample, histograms as cumulative
// `_bucket{le="..."}` lines ending in `+Inf`, then `_sum` and `_count`.
// Pure functions of their arguments; thread-safe.
#ifndef GCVLA_METRICS_TEXT_FORMAT_H_
#define GCVLA_METRICS_TEXT_FORMAT_H_

#include <string>
#include <vector>

#include "metrics/snapshot.h"

namespace gcvla {
namespace metrics {

// The Content-Type to serve FormatText()'s output with.
inline constexpr char kTextContentType[] =
    "text/plain; version=0.0.4; charset=utf-8";

// Families in the order given (Registry::Collect() sorts them by name).
std::string FormatText(const std::vector<FamilySnapshot>& families);

// `\` -> `\\`, `"` -> `\"`, newline -> `\n`, as label values need.
std::string EscapeLabelValue(const std::string& value);
// Shortest text that parses back to `value`; `+Inf`, `-Inf`, `NaN`.
std::string FormatValue(double value);

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_TEXT_FORMAT_H_

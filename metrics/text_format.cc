#include "metrics/text_format.h"

#include <charconv>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace gcvla {
namespace metrics {
namespace {

const char* TypeName(MetricType type) {
  switch (type) {
    case MetricType::kCounter:
      return "counter";
    case MetricType::kGauge:
      return "gauge";
    case MetricType::kHistogram:
      return "histogram";
  }
  return "untyped";
}

// HELP text escapes only `\` and newline.
std::string EscapeHelp(const std::string& help) {
  std::string out;
  for (char c : help) {
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '\n') {
      out += "\\n";
    } else {
      out += c;
    }
  }
  return out;
}

// `{a="x",b="y"}` for the family's labels plus an optional extra one (`le`);
// empty when there are none.
std::string Labels(const FamilySnapshot& family, const SeriesSnapshot& series,
                   const std::string& extra_name = "",
                   const std::string& extra_value = "") {
  std::string out;
  for (size_t i = 0; i < family.label_names.size(); ++i) {
    absl::StrAppend(&out, out.empty() ? "" : ",", family.label_names[i], "=\"",
                    EscapeLabelValue(series.label_values[i]), "\"");
  }
  if (!extra_name.empty()) {
    absl::StrAppend(&out, out.empty() ? "" : ",", extra_name, "=\"",
                    extra_value, "\"");
  }
  return out.empty() ? out : absl::StrCat("{", out, "}");
}

void AppendHistogram(const FamilySnapshot& family, const SeriesSnapshot& s,
                     std::string* out) {
  for (const auto& [bound, cumulative] : s.buckets) {
    absl::StrAppend(out, family.name, "_bucket",
                    Labels(family, s, "le", FormatValue(bound)), " ",
                    cumulative, "\n");
  }
  absl::StrAppend(out, family.name, "_bucket", Labels(family, s, "le", "+Inf"),
                  " ", s.count, "\n");
  absl::StrAppend(out, family.name, "_sum", Labels(family, s), " ",
                  FormatValue(s.sum), "\n");
  absl::StrAppend(out, family.name, "_count", Labels(family, s), " ", s.count,
                  "\n");
}

}  // namespace

std::string EscapeLabelValue(const std::string& value) {
  std::string out;
  for (char c : value) {
    if (c == '\\') {
      out += "\\\\";
    } else if (c == '"') {
      out += "\\\"";
    } else if (c == '\n') {
      out += "\\n";
    } else {
      out += c;
    }
  }
  return out;
}

std::string FormatValue(double value) {
  if (std::isnan(value)) return "NaN";
  if (std::isinf(value)) return value > 0 ? "+Inf" : "-Inf";
  // Fixed notation where it stays short (bucket bounds read "0.0001", not
  // "1e-04"), else the shortest of either; both round-trip exactly.
  char buffer[64];
  const double magnitude = std::fabs(value);
  const bool fixed = magnitude == 0 || (magnitude >= 1e-6 && magnitude < 1e15);
  const std::to_chars_result r =
      fixed ? std::to_chars(buffer, buffer + sizeof(buffer), value,
                            std::chars_format::fixed)
            : std::to_chars(buffer, buffer + sizeof(buffer), value);
  return std::string(buffer, r.ptr);
}

std::string FormatText(const std::vector<FamilySnapshot>& families) {
  std::string out;
  for (const FamilySnapshot& family : families) {
    absl::StrAppend(&out, "# HELP ", family.name, " ", EscapeHelp(family.help),
                    "\n# TYPE ", family.name, " ", TypeName(family.type), "\n");
    for (const SeriesSnapshot& series : family.series) {
      if (family.type == MetricType::kHistogram) {
        AppendHistogram(family, series, &out);
      } else {
        absl::StrAppend(&out, family.name, Labels(family, series), " ",
                        FormatValue(series.value), "\n");
      }
    }
  }
  return out;
}

}  // namespace metrics
}  // namespace gcvla

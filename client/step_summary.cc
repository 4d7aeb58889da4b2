#include "client/step_summary.h"

#include <cstdint>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/action_columns.h"
#include "proto/enum_names.h"

namespace gcvla::client {
namespace {

double Milliseconds(int64_t micros) {
  return static_cast<double>(micros) / 1e3;
}

const char* YesNo(bool value) { return value ? "yes" : "no"; }

std::string FirstActionRow(const v1::ActionChunk& chunk) {
  const std::vector<ActionColumn> columns = PhysicalActionColumns(chunk);
  if (chunk.horizon() == 0 || columns.empty() ||
      chunk.values_size() < static_cast<int>(chunk.action_dim())) {
    return "  no actions";
  }
  std::string line = absl::StrCat("  action 0 of ", chunk.horizon(), ":");
  for (const ActionColumn& column : columns) {
    absl::StrAppendFormat(&line, " %s=%+.4f", column.name,
                          chunk.values(static_cast<int>(column.index)));
  }
  return line;
}

bool AsksForRtc(const v1::ActOptions& asked) {
  const v1::RtcMode mode = asked.rtc().mode();
  return mode != v1::RTC_MODE_UNSPECIFIED && mode != v1::RTC_MODE_OFF;
}

std::string RtcLine(v1::RtcMode mode, const v1::RtcDiagnostics& rtc) {
  return absl::StrFormat(
      "  rtc %s applied=%s s=%d d=%d prefix_max_err=%.4f overlap_rms=%.4f "
      "w_max=%.2f",
      WireName(mode), YesNo(rtc.applied()), rtc.executed_steps(),
      rtc.delay_steps(), rtc.prefix_max_abs_error(), rtc.overlap_rms_error(),
      rtc.guidance_weight_max());
}

}  // namespace

std::string StepSummary(const v1::ActResponse& response,
                        const v1::ActOptions& asked) {
  const v1::ServerTiming& timing = response.timing();
  std::string line = absl::StrFormat(
      "step %d  batch %d  queue %.2f ms  compute %.2f ms  total %.2f ms",
      response.step(), timing.batch_size(), Milliseconds(timing.queue_us()),
      Milliseconds(timing.compute_us()), Milliseconds(timing.total_us()));
  if (response.has_gcrf()) {
    const v1::GcrfDiagnostics& gcrf = response.gcrf();
    absl::StrAppendFormat(
        &line, "  router p=%.3f intervened=%s mu_selected=%s |d|inf=%.4f",
        gcrf.router_probability(), YesNo(gcrf.intervened()),
        YesNo(gcrf.mu_selected()), gcrf.correction_inf_norm());
  }
  if (AsksForRtc(asked) && response.has_rtc()) {
    absl::StrAppend(&line, "\n", RtcLine(asked.rtc().mode(), response.rtc()));
  }
  return absl::StrCat(line, "\n", FirstActionRow(response.actions()));
}

}  // namespace gcvla::client

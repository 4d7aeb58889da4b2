#ifndef GCVLA_CLIENT_STEP_SUMMARY_H_
#define GCVLA_CLIENT_STEP_SUMMARY_H_

// The CLI's default view of one ActResponse: two lines a person can scan per
// step instead of the JSON (response_json.h). Stateless; safe from any
// thread.

#include <string>

#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// Line 1: "step 3  batch 4  queue 0.21 ms  compute 5.87 ms  total 6.40 ms",
// then, when the response carries GCRF diagnostics, "  router p=0.412
// intervened=no mu_selected=yes |d|inf=0.0123" (intervened is b_t after the
// request's GCRF mode; |d|inf is ||d_t||_inf). Line 2: the first action row's
// physical dims by name, "  action 0 of 10: dx=+0.0059 ... gripper=+0.9000",
// or "  no actions". Joined by '\n', with none at the end. When `asked`
// (the request's options) asked for real-time chunking, a line between
// them: "  rtc guided applied=yes s=5 d=2 prefix_max_err=0.0012
// overlap_rms=0.0345 w_max=10.00" (applied=no on an episode's first step;
// the errors are in the chunk's action units).
std::string StepSummary(const v1::ActResponse& response,
                        const v1::ActOptions& asked = v1::ActOptions());

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_STEP_SUMMARY_H_

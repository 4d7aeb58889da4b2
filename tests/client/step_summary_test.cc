#include "client/step_summary.h"

#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

v1::ActResponse HandBuiltResponse() {
  v1::ActResponse response;
  response.set_step(3);
  v1::ActionChunk* actions = response.mutable_actions();
  actions->set_horizon(2);
  actions->set_action_dim(4);
  for (float v : {0.005850685f, 9.f, -0.0123f, 9.f, 1.f, 2.f, 3.f, 4.f}) {
    actions->add_values(v);
  }
  actions->add_physical_dims(0);
  actions->add_physical_dims(2);
  actions->add_dim_names("left_dx");
  actions->add_dim_names("left_gripper");
  v1::ServerTiming* timing = response.mutable_timing();
  timing->set_queue_us(210);
  timing->set_preprocess_us(300);
  timing->set_compute_us(5874);
  timing->set_total_us(6400);
  timing->set_batch_size(4);
  return response;
}

TEST(StepSummaryTest, NamesTimingRouterAndFirstActionRow) {
  v1::ActResponse response = HandBuiltResponse();
  v1::GcrfDiagnostics* gcrf = response.mutable_gcrf();
  gcrf->set_router_probability(0.4123f);
  gcrf->set_intervened(false);
  gcrf->set_mu_selected(true);
  gcrf->set_correction_inf_norm(0.01234f);

  EXPECT_EQ(StepSummary(response),
            "step 3  batch 4  queue 0.21 ms  compute 5.87 ms  total 6.40 ms"
            "  router p=0.412 intervened=no mu_selected=yes |d|inf=0.0123\n"
            "  action 0 of 2: left_dx=+0.0059 left_gripper=-0.0123");
}

TEST(StepSummaryTest, WithoutDiagnosticsLeavesOutTheRouter) {
  EXPECT_EQ(StepSummary(HandBuiltResponse()),
            "step 3  batch 4  queue 0.21 ms  compute 5.87 ms  total 6.40 ms\n"
            "  action 0 of 2: left_dx=+0.0059 left_gripper=-0.0123");
}

v1::ActOptions GuidedOptions() {
  v1::ActOptions options;
  options.mutable_rtc()->set_mode(v1::RTC_MODE_GUIDED);
  return options;
}

TEST(StepSummaryTest, RtcLineWhenTheRequestAskedForIt) {
  v1::ActResponse response = HandBuiltResponse();
  v1::RtcDiagnostics* rtc = response.mutable_rtc();
  rtc->set_applied(true);
  rtc->set_executed_steps(5);
  rtc->set_delay_steps(2);
  rtc->set_prefix_max_abs_error(0.00123f);
  rtc->set_overlap_rms_error(0.0345f);
  rtc->set_guidance_weight_max(10.f);

  EXPECT_EQ(StepSummary(response, GuidedOptions()),
            "step 3  batch 4  queue 0.21 ms  compute 5.87 ms  total 6.40 ms\n"
            "  rtc guided applied=yes s=5 d=2 prefix_max_err=0.0012 "
            "overlap_rms=0.0345 w_max=10.00\n"
            "  action 0 of 2: left_dx=+0.0059 left_gripper=-0.0123");
}

TEST(StepSummaryTest, FirstRtcStepSaysNotAppliedAndNoRtcAskedHasNoLine) {
  v1::ActResponse response = HandBuiltResponse();
  response.mutable_rtc();  // all zero: not applied

  EXPECT_EQ(StepSummary(response, GuidedOptions()),
            "step 3  batch 4  queue 0.21 ms  compute 5.87 ms  total 6.40 ms\n"
            "  rtc guided applied=no s=0 d=0 prefix_max_err=0.0000 "
            "overlap_rms=0.0000 w_max=0.00\n"
            "  action 0 of 2: left_dx=+0.0059 left_gripper=-0.0123");
  v1::ActOptions off;
  off.mutable_rtc()->set_mode(v1::RTC_MODE_OFF);
  EXPECT_EQ(StepSummary(response, off), StepSummary(HandBuiltResponse()));
  EXPECT_EQ(StepSummary(response), StepSummary(HandBuiltResponse()));
}

TEST(StepSummaryTest, ShortOrEmptyChunkSaysNoActions) {
  v1::ActResponse response = HandBuiltResponse();
  response.mutable_actions()->mutable_values()->Truncate(3);

  EXPECT_EQ(StepSummary(response),
            "step 3  batch 4  queue 0.21 ms  compute 5.87 ms  total 6.40 ms\n"
            "  no actions");
}

}  // namespace
}  // namespace gcvla::client

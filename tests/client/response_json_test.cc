#include "client/response_json.h"

#include <string>

#include "client/json_text.h"
#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

using nlohmann::json;

v1::ActResponse HandBuiltResponse() {
  v1::ActResponse response;
  response.set_episode_id("ep-7");
  response.set_step(3);
  response.set_seed(11);
  response.set_model_fingerprint("fp-abc");
  response.mutable_next_state()->set_blob("abcd");
  v1::ActionChunk* actions = response.mutable_actions();
  actions->set_horizon(2);
  actions->set_action_dim(4);
  for (float v : {0.1f, 0.2f, 0.3f, 0.4f, 1.f, 2.f, 3.f, 4.f}) {
    actions->add_values(v);
  }
  actions->add_physical_dims(0);
  actions->add_physical_dims(2);
  actions->add_dim_names("left_dx");
  actions->add_dim_names("left_gripper");
  v1::ServerTiming* timing = response.mutable_timing();
  timing->set_queue_us(10);
  timing->set_preprocess_us(20);
  timing->set_compute_us(30);
  timing->set_total_us(70);
  timing->set_batch_size(2);
  return response;
}

TEST(ActResponseToJsonTest, SummaryResponseHasExactKeysAndValues) {
  v1::ActResponse response = HandBuiltResponse();
  v1::GcrfDiagnostics* gcrf = response.mutable_gcrf();
  gcrf->set_router_probability(0.75f);
  gcrf->set_router_decision(true);
  gcrf->set_intervened(true);
  gcrf->set_q_mu(0.5f);
  gcrf->set_q_zero(-0.25f);
  gcrf->set_mu_selected(true);
  gcrf->set_correction_inf_norm(0.125f);
  gcrf->set_placement(v1::RESIDUAL_PLACEMENT_ALL_STEPS);
  gcrf->set_mode(v1::GCRF_MODE_ROUTER);
  v1::GcDiagnostics* gc = response.mutable_gc();
  for (bool valid : {true, false, true}) gc->add_slot_valid(valid);
  for (float c : {0.5f, 0.9f, 0.25f}) gc->add_confidence(c);
  gc->set_valid_slots(2);

  const json expected = json::parse(R"({
    "episode_id": "ep-7", "step": 3, "seed": 11,
    "model_fingerprint": "fp-abc", "next_state_bytes": 4,
    "dim_names": ["left_dx", "left_gripper"],
    "actions": [[0.1, 0.3], [1, 3]],
    "timing": {"queue_us": 10, "preprocess_us": 20, "compute_us": 30,
               "total_us": 70, "batch_size": 2},
    "gcrf": {"router_probability": 0.75, "router_decision": true,
             "intervened": true, "q_mu": 0.5,
             "q_zero": -0.25, "mu_selected": true,
             "correction_inf_norm": 0.125,
             "placement": "all_steps", "mode": "router"},
    "gc": {"valid_slots": 2, "mean_confidence": 0.375}
  })");
  const json got = ActResponseToJson(response);

  EXPECT_EQ(got, expected) << got.dump(2);
  // Printed as the float's shortest form, not 0.10000000149011612.
  EXPECT_EQ(got["actions"][0][0].dump(), "0.1");
}

TEST(ActResponseToJsonTest, RtcDiagnosticsUnderTheirProtoNames) {
  v1::ActResponse response = HandBuiltResponse();
  v1::RtcDiagnostics* rtc = response.mutable_rtc();
  rtc->set_applied(true);
  rtc->set_executed_steps(5);
  rtc->set_delay_steps(2);
  rtc->set_prefix_max_abs_error(0.1f);
  rtc->set_overlap_rms_error(0.25f);
  rtc->set_guidance_weight_max(10.f);

  const json got = ActResponseToJson(response);

  EXPECT_EQ(got.at("rtc"), json::parse(R"({
    "applied": true, "executed_steps": 5, "delay_steps": 2,
    "prefix_max_abs_error": 0.1, "overlap_rms_error": 0.25,
    "guidance_weight_max": 10})"))
      << got.dump(2);
  EXPECT_EQ(got["rtc"]["prefix_max_abs_error"].dump(), "0.1");
  EXPECT_FALSE(ActResponseToJson(HandBuiltResponse()).contains("rtc"));
}

TEST(ActResponseToJsonTest, TransportRowsReplaceActionsInsteadOfDuplicating) {
  ActResponseJsonOptions options;
  options.transport_rows = true;

  const json got = ActResponseToJson(HandBuiltResponse(), options);

  EXPECT_EQ(got["rows"], json::parse("[[0.1, 0.2, 0.3, 0.4], [1, 2, 3, 4]]"));
  EXPECT_EQ(got["physical_dims"], json::parse("[0, 2]"));
  EXPECT_EQ(got["dim_names"], json::parse(R"(["left_dx", "left_gripper"])"));
  EXPECT_FALSE(got.contains("actions"));
}

TEST(ActResponseToJsonTest, DefaultLayoutHasNoRawRows) {
  const json got = ActResponseToJson(HandBuiltResponse());

  EXPECT_FALSE(got.contains("rows"));
  EXPECT_FALSE(got.contains("physical_dims"));
  EXPECT_EQ(got["actions"].size(), 2u);
}

TEST(ActResponseToJsonTest, UnnamedOrOutOfRowDimsAreNamedByIndexOrLeftOut) {
  v1::ActResponse response = HandBuiltResponse();
  v1::ActionChunk* actions = response.mutable_actions();
  actions->add_physical_dims(9);  // beyond action_dim 4
  actions->clear_dim_names();

  const json got = ActResponseToJson(response);

  EXPECT_EQ(got["dim_names"], json::parse(R"(["dim0", "dim2"])"));
  EXPECT_EQ(got["actions"], json::parse("[[0.1, 0.3], [1, 3]]"));
}

TEST(ActResponseToJsonTest, JsonTextPrintsEveryFloatShortest) {
  v1::ActResponse response = HandBuiltResponse();
  response.mutable_actions()->set_values(0, 0.005850685f);
  response.mutable_gcrf()->set_router_probability(0.412f);
  response.mutable_gc()->add_confidence(0.3f);
  v1::ViewMagnitudeMap* map = response.mutable_gc()->add_magnitude_maps();
  map->set_slot(v1::CAMERA_SLOT_HEAD);
  map->add_values(0.7f);

  const std::string text = JsonText(ActResponseToJson(response));

  EXPECT_NE(text.find(R"("actions":[[0.005850685,0.3],[1.0,3.0]])"),
            std::string::npos)
      << text;
  EXPECT_NE(text.find(R"("router_probability":0.412})"), std::string::npos)
      << text;
  EXPECT_NE(text.find(R"("mean_confidence":0.3)"), std::string::npos) << text;
  EXPECT_NE(text.find(R"("magnitude_maps":{"head":[0.7]})"), std::string::npos)
      << text;
  // One action layout only: the chunk's values appear once.
  EXPECT_EQ(text.find("0.005850685", text.find("0.005850685") + 1),
            std::string::npos)
      << text;
}

TEST(ActResponseToJsonTest, FullDiagnosticsAddTokensAndMapsByViewName) {
  v1::ActResponse response = HandBuiltResponse();
  v1::GcDiagnostics* gc = response.mutable_gc();
  gc->add_slot_valid(false);
  gc->add_confidence(0.5f);
  gc->add_tokens(5);
  gc->add_tokens(7);
  v1::ViewMagnitudeMap* map = gc->add_magnitude_maps();
  map->set_slot(v1::CAMERA_SLOT_WRIST_RIGHT);
  map->add_values(0.5f);
  map->add_values(2.f);

  const json got = ActResponseToJson(response);

  EXPECT_EQ(got["gc"], json::parse(R"({
    "valid_slots": 0, "mean_confidence": null, "tokens": [5, 7],
    "magnitude_maps": {"wrist_right": [0.5, 2]}})"));
  EXPECT_FALSE(got.contains("gcrf"));
}

TEST(ActResponseToJsonTest, ShortValuesGiveOnlyFullRows) {
  v1::ActResponse response = HandBuiltResponse();
  response.mutable_actions()->mutable_values()->Truncate(6);

  const json got = ActResponseToJson(response);

  EXPECT_EQ(got["actions"], json::parse("[[0.1, 0.3]]"));
}

TEST(ModelInfoToJsonTest, ParsesConfigJsonAndNamesSlots) {
  v1::ModelInfo info;
  info.set_config_name("tiny");
  info.set_config_json(R"({"name": "tiny"})");
  info.add_camera_slots(v1::CAMERA_SLOT_HEAD);
  info.add_camera_slots(v1::CAMERA_SLOT_WRIST_LEFT);
  info.set_state_dim(14);
  info.add_dim_names("left_dx");
  info.set_residual_scale_epsilon(0.1f);

  const json got = ModelInfoToJson(info);

  EXPECT_EQ(got["config_json"], json::parse(R"({"name": "tiny"})"));
  EXPECT_EQ(got["camera_slots"], json::parse(R"(["head", "wrist_left"])"));
  EXPECT_EQ(got["state_dim"], 14);
  EXPECT_EQ(got["dim_names"], json::parse(R"(["left_dx"])"));
  EXPECT_EQ(got["residual_scale_epsilon"].dump(), "0.1");
  EXPECT_EQ(got.size(), 16u);
}

}  // namespace
}  // namespace gcvla::client

// Tests for ModelConfig JSON parsing/validation, the shipped configs, and
// byte-level instruction tokenization.
#include <cfloat>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "models/act_types.h"
#include "models/model_config.h"
#include "nlohmann/json.hpp"

namespace gcvla {
namespace {

using ::testing::ElementsAre;
using ::testing::ElementsAreArray;
using ::testing::HasSubstr;
using ::testing::Not;
using ::testing::StartsWith;
using Json = nlohmann::json;

std::string ShippedConfigText(const std::string& name) {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/" + name +
                   ".json");
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

ModelConfig ShippedConfig(const std::string& name) {
  absl::StatusOr<ModelConfig> config =
      ModelConfig::FromJson(ShippedConfigText(name));
  EXPECT_TRUE(config.ok()) << name << ": " << config.status();
  return config.ok() ? *config : ModelConfig();
}

TEST(ShippedConfigTest, TinyHasTheDocumentedValues) {
  const ModelConfig c = ShippedConfig("tiny");
  EXPECT_EQ(c.name, "tiny");
  EXPECT_EQ(c.image_size, 32);
  EXPECT_EQ(c.patch_size, 8);
  EXPECT_EQ(c.resize_policy, ResizePolicy::kLetterbox);
  EXPECT_EQ(c.max_text_tokens, 32);
  EXPECT_EQ(c.state_dim, 8);
  EXPECT_EQ(c.vlm_hidden_dim, 64);
  EXPECT_EQ(c.vlm_num_heads, 4);
  EXPECT_EQ(c.vlm_mlp_dim, 256);
  EXPECT_EQ(c.backbone_layers, 2);
  EXPECT_EQ(c.gc_layers, 1);
  EXPECT_EQ(c.gc_codebook_size, 64);
  EXPECT_EQ(c.gc_codebook_dim, 16);
  EXPECT_EQ(c.reader_num_queries, 8);
  EXPECT_THAT(c.reader_blocks, ElementsAre(0, 1));
  EXPECT_EQ(c.action_hidden_dim, 64);
  EXPECT_EQ(c.action_num_heads, 4);
  EXPECT_EQ(c.action_mlp_dim, 256);
  EXPECT_EQ(c.action_layers, 2);
  EXPECT_EQ(c.action_horizon, 10);
  EXPECT_EQ(c.action_dim, 32);
  EXPECT_THAT(c.physical_dims, ElementsAre(0, 1, 2, 3, 4, 5, 6));
  EXPECT_THAT(c.dim_names,
              ElementsAre("dx", "dy", "dz", "drx", "dry", "drz", "gripper"));
  EXPECT_EQ(c.flow_steps, 10);
  EXPECT_EQ(c.conventions.flow_time, FlowTimeConvention::kNoiseAt0DataAt1);
  EXPECT_EQ(c.conventions.v_base_bar,
            BaseVelocityConvention::kMeanMaskedK0Velocity);
  EXPECT_EQ(c.conventions.h_flow,
            FlowHistoryConvention::kProjectedMeanMaskedXNAndMeanBD);
  EXPECT_EQ(c.gcrf_context_part_dim, 32);
  EXPECT_EQ(c.gcrf_hidden_dim, 64);
  EXPECT_EQ(c.residual_scale_epsilon, 0.2f);
  EXPECT_EQ(c.selection_margin, 0.0f);
  EXPECT_EQ(c.router_threshold, 0.5f);
  EXPECT_EQ(c.state_mean, std::vector<float>(8, 0.f));
  EXPECT_EQ(c.state_std, std::vector<float>(8, 1.f));
  EXPECT_EQ(c.action_mean, std::vector<float>(32, 0.f));
  std::vector<float> action_std(32, 1.f);
  for (int i = 0; i < 7; ++i) action_std[i] = 0.05f;
  EXPECT_EQ(c.action_std, action_std);
  // Derived layout: 4x4 patches per view; 32 text + 1 state + 48 + 300 GC.
  EXPECT_EQ(c.num_patches_per_view(), 16);
  EXPECT_EQ(c.gcrf_context_dim(), 96);
  EXPECT_EQ(c.vlm_sequence_length(), 381);
}

TEST(ShippedConfigTest, SmallAndBaseAreBimanual) {
  const std::vector<std::string> names = {
      "left.dx",   "left.dy",      "left.dz",   "left.drx",     "left.dry",
      "left.drz",  "left.gripper", "right.dx",  "right.dy",     "right.dz",
      "right.drx", "right.dry",    "right.drz", "right.gripper"};
  const ModelConfig small = ShippedConfig("small");
  EXPECT_EQ(small.image_size, 64);
  EXPECT_EQ(small.max_text_tokens, 48);
  EXPECT_EQ(small.state_dim, 14);
  EXPECT_EQ(small.backbone_layers + small.gc_layers, 6);
  EXPECT_EQ(small.gc_codebook_size * small.gc_codebook_dim, 256 * 32);
  EXPECT_THAT(small.reader_blocks, ElementsAre(0, 2));
  EXPECT_EQ(small.action_layers, 4);
  EXPECT_EQ(small.gcrf_hidden_dim, 128);
  EXPECT_THAT(small.dim_names, ElementsAreArray(names));
  EXPECT_EQ(small.physical_dims.size(), 14u);
  EXPECT_EQ(small.physical_dims.back(), 13);

  const ModelConfig base = ShippedConfig("base");
  EXPECT_EQ(base.image_size, 224);
  EXPECT_EQ(base.patch_size, 16);
  EXPECT_EQ(base.num_patches_per_view(), 196);
  EXPECT_EQ(base.vlm_hidden_dim, 512);
  EXPECT_EQ(base.vlm_num_heads, 8);
  EXPECT_EQ(base.backbone_layers, 12);
  EXPECT_EQ(base.gc_layers, 4);
  EXPECT_EQ(base.gc_codebook_size, 1024);
  EXPECT_EQ(base.gc_codebook_dim, 64);
  EXPECT_THAT(base.reader_blocks, ElementsAre(0, 2, 4, 6));
  EXPECT_EQ(base.action_hidden_dim, 384);
  EXPECT_EQ(base.action_num_heads, 6);
  EXPECT_EQ(base.action_layers, 8);
  EXPECT_EQ(base.gcrf_hidden_dim, 256);
  EXPECT_THAT(base.dim_names, ElementsAreArray(names));
}

TEST(ShippedConfigTest, FilesAreCanonicalAndRoundTrip) {
  for (const std::string name : {"tiny", "small", "base"}) {
    SCOPED_TRACE(name);
    const std::string text = ShippedConfigText(name);
    const ModelConfig config = ShippedConfig(name);
    EXPECT_EQ(config.name, name);
    EXPECT_EQ(config.ToJson(), text);  // shipped in canonical form
    absl::StatusOr<ModelConfig> again = ModelConfig::FromJson(config.ToJson());
    ASSERT_TRUE(again.ok()) << again.status();
    EXPECT_TRUE(*again == config);
    EXPECT_EQ(again->ToJson(), config.ToJson());
  }
}

// The JSON names are the contract with training code and the Python
// reference: pinned here so a rename cannot pass unnoticed.
TEST(ShippedConfigTest, EveryConfigStatesTheImplementedConventions) {
  for (const std::string name : {"tiny", "small", "base"}) {
    SCOPED_TRACE(name);
    const Json json = Json::parse(ShippedConfigText(name));
    EXPECT_EQ(json.at("conventions"),
              Json({{"flow_time", "noise_at_0_data_at_1"},
                    {"v_base_bar", "mean_masked_k0_velocity"},
                    {"h_flow", "projected_mean_masked_x_N_and_mean_b_d"}}));
  }
}

TEST(ModelConfigTest, ToJsonWritesTheConventionsAndReadsThemBack) {
  const ModelConfig c = ShippedConfig("tiny");
  const std::string text = c.ToJson();
  EXPECT_THAT(text,
              HasSubstr("  \"conventions\": {\n"
                        "    \"flow_time\": \"noise_at_0_data_at_1\",\n"
                        "    \"h_flow\": "
                        "\"projected_mean_masked_x_N_and_mean_b_d\",\n"
                        "    \"v_base_bar\": \"mean_masked_k0_velocity\"\n"
                        "  },\n"));
  absl::StatusOr<ModelConfig> back = ModelConfig::FromJson(text);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(*back == c);
  EXPECT_EQ(back->ToJson(), text);
}

// A package from before the section existed cannot say how it was trained;
// the loader refuses it and says what to add.
TEST(ModelConfigTest, RefusesAPackageThatStatesNoConventions) {
  Json json = Json::parse(ShippedConfigText("tiny"));
  json.erase("conventions");
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(json.dump(2));
  ASSERT_FALSE(config.ok());
  EXPECT_EQ(config.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(config.status().message(),
            "config.json: conventions is missing: a package must state the "
            "conventions it was trained under; this server implements "
            "\"conventions\": {\"flow_time\":\"noise_at_0_data_at_1\","
            "\"h_flow\":\"projected_mean_masked_x_N_and_mean_b_d\","
            "\"v_base_bar\":\"mean_masked_k0_velocity\"}");
}

TEST(ModelConfigTest, FloatsRoundTripBitExactWithShortText) {
  ModelConfig c = ShippedConfig("tiny");
  c.resize_policy = ResizePolicy::kStretch;
  c.residual_scale_epsilon = 0.1f;
  c.selection_margin = -1.f / 3.f;
  c.router_threshold = 0.7f;
  c.state_mean = {FLT_MAX, -FLT_MAX, FLT_MIN,  1e-45f,
                  -0.f,    1e-7f,    3.14159f, 123456.789f};
  c.state_std = {0.05f, 1.f / 3.f, 2.f / 7.f, 1e-30f, 1e30f, 0.1f, 0.2f, 0.3f};
  const std::string text = c.ToJson();
  absl::StatusOr<ModelConfig> back = ModelConfig::FromJson(text);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(*back == c);
  EXPECT_EQ(back->ToJson(), text);
  EXPECT_EQ(back->resize_policy, ResizePolicy::kStretch);
  EXPECT_EQ(back->selection_margin, -1.f / 3.f);
  EXPECT_EQ(back->state_mean[0], FLT_MAX);
  EXPECT_EQ(back->state_mean[3], 1e-45f);
  EXPECT_TRUE(std::signbit(back->state_mean[4]));
  // Shortest text, not the double expansion of the float.
  EXPECT_THAT(text, HasSubstr("\"router_threshold\": 0.7,\n"));
  EXPECT_THAT(text, HasSubstr("\"residual_scale_epsilon\": 0.1,\n"));
  EXPECT_THAT(text, HasSubstr("\"selection_margin\": -0.33333334\n"));
  EXPECT_THAT(text, HasSubstr("      3.4028235e+38,\n"));
}

TEST(ModelConfigTest, EqualityComparesEveryField) {
  const ModelConfig a = ShippedConfig("tiny");
  ModelConfig b = a;
  EXPECT_TRUE(a == b);
  b.action_std[31] = 0.5f;
  EXPECT_FALSE(a == b);
  b = a;
  b.dim_names[6] = "grip";
  EXPECT_FALSE(a == b);
  b = a;
  b.router_threshold = 0.51f;
  EXPECT_FALSE(a == b);
  // Each convention enum has one value today, so no field can differ yet;
  // Tie() lists them so that a second value is compared when it is added.
  b = a;
  b.rtc = RtcConfig();  // the defaults, but stated
  EXPECT_FALSE(a == b);
  ModelConfig c = b;
  c.rtc->prefix_max_delay_steps = 2;
  EXPECT_FALSE(b == c);
}

// The section is optional: the shipped configs have none, so their bytes
// and the fingerprints of the packages made from them stay what they were,
// and an absent section means the documented defaults.
TEST(ModelConfigTest, RtcSectionIsOptionalWithDocumentedDefaults) {
  for (const std::string name : {"tiny", "small", "base"}) {
    SCOPED_TRACE(name);
    const ModelConfig c = ShippedConfig(name);
    EXPECT_FALSE(c.rtc.has_value());
    EXPECT_THAT(c.ToJson(), Not(HasSubstr("\"rtc\"")));
    EXPECT_EQ(c.rtc_settings().max_guidance_weight, 10.0f);
    EXPECT_FALSE(c.rtc_settings().prefix_trained);
    EXPECT_EQ(c.rtc_settings().prefix_max_delay_steps, 0);
  }
}

TEST(ModelConfigTest, RtcSectionRoundTripsInCanonicalForm) {
  ModelConfig c = ShippedConfig("tiny");
  c.rtc = RtcConfig{/*max_guidance_weight=*/5.5f, /*prefix_trained=*/true,
                    /*prefix_max_delay_steps=*/4};
  const std::string text = c.ToJson();
  EXPECT_THAT(text, HasSubstr("  \"rtc\": {\n"
                              "    \"max_guidance_weight\": 5.5,\n"
                              "    \"prefix_max_delay_steps\": 4,\n"
                              "    \"prefix_trained\": true\n"
                              "  },\n"));
  absl::StatusOr<ModelConfig> back = ModelConfig::FromJson(text);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(*back == c);
  EXPECT_EQ(back->ToJson(), text);
  EXPECT_EQ(back->rtc_settings().max_guidance_weight, 5.5f);
  EXPECT_TRUE(back->rtc_settings().prefix_trained);
  EXPECT_EQ(back->rtc_settings().prefix_max_delay_steps, 4);
}

Json ValidRtc() {
  return {{"max_guidance_weight", 10},
          {"prefix_trained", true},
          {"prefix_max_delay_steps", 3}};
}

struct BadConfigCase {
  const char* what;
  std::function<void(Json&)> mutate;
  const char* message;  // after the "config.json: " prefix
};

// Each case breaks one rule of the tiny config.
std::vector<BadConfigCase> BadConfigCases() {
  return {
      {"patch does not divide", [](Json& j) { j["image"]["patch_size"] = 5; },
       "image.patch_size=5 must divide image.size=32"},
      {"image too large", [](Json& j) { j["image"]["size"] = 2048; },
       "image.size=2048 must be in [8, 1024]"},
      {"patch too small", [](Json& j) { j["image"]["patch_size"] = 1; },
       "image.patch_size=1 must be in [2, 64]"},
      {"resize policy", [](Json& j) { j["image"]["resize_policy"] = "crop"; },
       "image.resize_policy=\"crop\" must be \"letterbox\" or \"stretch\""},
      {"string for int", [](Json& j) { j["text"]["max_tokens"] = "32"; },
       "text.max_tokens must be an integer, got \"32\""},
      {"fraction for int", [](Json& j) { j["flow"]["num_steps"] = 2.5; },
       "flow.num_steps must be an integer, got 2.5"},
      {"heads do not divide", [](Json& j) { j["vlm"]["num_heads"] = 5; },
       "vlm.num_heads=5 must divide vlm.hidden_dim=64"},
      {"expert heads", [](Json& j) { j["action_expert"]["num_heads"] = 3; },
       "action_expert.num_heads=3 must divide action_expert.hidden_dim=64"},
      {"format version", [](Json& j) { j["format_version"] = 2; },
       "format_version=2 is not supported (expected 1)"},
      {"unknown nested key", [](Json& j) { j["image"]["sizee"] = 32; },
       "unknown key image.sizee"},
      {"unknown top key", [](Json& j) { j["_comment"] = "hi"; },
       "unknown key _comment"},
      {"missing field", [](Json& j) { j["gcrf"].erase("router_threshold"); },
       "gcrf.router_threshold is missing"},
      {"missing section", [](Json& j) { j.erase("flow"); }, "flow is missing"},
      {"section not object", [](Json& j) { j["vlm"] = 3; },
       "vlm must be an object, got 3"},
      {"no backbone", [](Json& j) { j["vlm"]["backbone_layers"] = 0; },
       "vlm.backbone_layers=0 must be in [1, 128]"},
      {"codebook size", [](Json& j) { j["gc"]["codebook_size"] = 1; },
       "gc.codebook_size=1 must be in [2, 65536]"},
      {"state dim", [](Json& j) { j["state_dim"] = 0; },
       "state_dim=0 must be in [1, 256]"},
      {"reader order",
       [](Json& j) {
         j["reader"]["blocks"] = {1, 0};
       },
       "reader.blocks must be strictly increasing, but [1]=0 follows 1"},
      {"reader block range",
       [](Json& j) {
         j["reader"]["blocks"] = {0, 2};
       },
       "reader.blocks[1]=2 must be in [0, 2) (action_expert.layers=2)"},
      {"physical dim range",
       [](Json& j) { j["action"]["physical_dims"][6] = 32; },
       "action.physical_dims[6]=32 must be in [0, 32) (action.dim=32)"},
      {"no physical dims",
       [](Json& j) { j["action"]["physical_dims"] = Json::array(); },
       "action.physical_dims must not be empty"},
      {"names length", [](Json& j) { j["action"]["dim_names"].erase(6); },
       "action.dim_names has 6 names but action.physical_dims has 7 entries"},
      {"duplicate name", [](Json& j) { j["action"]["dim_names"][1] = "dx"; },
       "action.dim_names[1]=\"dx\" repeats action.dim_names[0]"},
      {"empty name", [](Json& j) { j["action"]["dim_names"][2] = ""; },
       "action.dim_names[2] is empty"},
      {"epsilon zero", [](Json& j) { j["gcrf"]["residual_scale_epsilon"] = 0; },
       "gcrf.residual_scale_epsilon=0.0 must be in (0.0, 10.0]"},
      {"margin range", [](Json& j) { j["gcrf"]["selection_margin"] = 200; },
       "gcrf.selection_margin=200.0 must be in [-100.0, 100.0]"},
      {"threshold range", [](Json& j) { j["gcrf"]["router_threshold"] = 1.5; },
       "gcrf.router_threshold=1.5 must be in [0.0, 1.0]"},
      {"zero std", [](Json& j) { j["normalization"]["state_std"][3] = 0; },
       "normalization.state_std[3]=0.0 must be > 0"},
      {"stats length",
       [](Json& j) { j["normalization"]["action_mean"].erase(0); },
       "normalization.action_mean has 31 values, expected action.dim=32"},
      {"float overflow",
       [](Json& j) { j["normalization"]["action_std"][0] = 1e39; },
       "normalization.action_std[0] must be a finite 32-bit float, got 1e+39"},
      {"string for float",
       [](Json& j) { j["normalization"]["state_mean"][0] = "x"; },
       "normalization.state_mean[0] must be a finite 32-bit float, got \"x\""},
      {"empty name field", [](Json& j) { j["name"] = ""; },
       "name must not be empty"},
      {"reversed flow time",
       [](Json& j) { j["conventions"]["flow_time"] = "data_at_0_noise_at_1"; },
       "conventions.flow_time=\"data_at_0_noise_at_1\" is not implemented; "
       "this server implements \"noise_at_0_data_at_1\""},
      {"other v_base summary",
       [](Json& j) { j["conventions"]["v_base_bar"] = "k0_velocity_row_0"; },
       "conventions.v_base_bar=\"k0_velocity_row_0\" is not implemented; "
       "this server implements \"mean_masked_k0_velocity\""},
      {"other h_flow", [](Json& j) { j["conventions"]["h_flow"] = "zeros"; },
       "conventions.h_flow=\"zeros\" is not implemented; this server "
       "implements \"projected_mean_masked_x_N_and_mean_b_d\""},
      {"convention not a string",
       [](Json& j) { j["conventions"]["flow_time"] = 1; },
       "conventions.flow_time must be a string, got 1"},
      {"convention missing", [](Json& j) { j["conventions"].erase("h_flow"); },
       "conventions.h_flow is missing"},
      {"unknown convention",
       [](Json& j) { j["conventions"]["tau_schedule"] = "uniform"; },
       "unknown key conventions.tau_schedule"},
      {"conventions not object", [](Json& j) { j["conventions"] = "v1"; },
       "conventions must be an object, got \"v1\""},
      {"unknown rtc key",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"]["beta"] = 5;
       },
       "unknown key rtc.beta"},
      {"rtc key missing",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"].erase("prefix_trained");
       },
       "rtc.prefix_trained is missing"},
      {"rtc not object", [](Json& j) { j["rtc"] = true; },
       "rtc must be an object, got true"},
      {"guidance weight zero",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"]["max_guidance_weight"] = 0;
       },
       "rtc.max_guidance_weight=0.0 must be in (0.0, 1000.0]"},
      {"guidance weight huge",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"]["max_guidance_weight"] = 1e4;
       },
       "rtc.max_guidance_weight=10000.0 must be in (0.0, 1000.0]"},
      {"prefix_trained not a bool",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"]["prefix_trained"] = 1;
       },
       "rtc.prefix_trained must be true or false, got 1"},
      {"delay beyond the horizon",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"]["prefix_max_delay_steps"] = 11;
       },
       "rtc.prefix_max_delay_steps=11 must be in [0, 10]"},
      {"trained without a delay",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"]["prefix_max_delay_steps"] = 0;
       },
       "rtc.prefix_max_delay_steps=0 must be >= 1 when "
       "rtc.prefix_trained=true"},
      {"a delay without training",
       [](Json& j) {
         j["rtc"] = ValidRtc();
         j["rtc"]["prefix_trained"] = false;
       },
       "rtc.prefix_max_delay_steps=3 must be 0 when rtc.prefix_trained=false"},
  };
}

TEST(ModelConfigTest, RefusesBadConfigsNamingThePath) {
  const Json tiny = Json::parse(ShippedConfigText("tiny"));
  const std::vector<BadConfigCase> cases = BadConfigCases();
  ASSERT_GE(cases.size(), 12u);
  for (const BadConfigCase& c : cases) {
    SCOPED_TRACE(c.what);
    Json json = tiny;
    c.mutate(json);
    absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(json.dump(2));
    ASSERT_FALSE(config.ok());
    EXPECT_EQ(config.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(config.status().message()),
                StartsWith("config.json: "));
    EXPECT_THAT(std::string(config.status().message()), HasSubstr(c.message));
  }
}

TEST(ModelConfigTest, RefusesTextThatIsNotAJsonObject) {
  EXPECT_EQ(ModelConfig::FromJson("{\"name\": ").status().message(),
            "config.json: not valid JSON");
  EXPECT_EQ(ModelConfig::FromJson("[1]").status().message(),
            "config.json: must be a JSON object");
}

// ---------------------------------------------------------------------------
// TokenizeInstruction

TEST(TokenizeInstructionTest, WrapsBytesInBosEosAndPads) {
  EXPECT_THAT(TokenizeInstruction("hi", 6),
              ElementsAre(kTextBos, 'h', 'i', kTextEos, kTextPad, kTextPad));
  EXPECT_THAT(TokenizeInstruction("", 4),
              ElementsAre(kTextBos, kTextEos, kTextPad, kTextPad));
}

TEST(TokenizeInstructionTest, TruncatesBytesButKeepsEos) {
  EXPECT_THAT(TokenizeInstruction("abcdef", 5),
              ElementsAre(kTextBos, 'a', 'b', 'c', kTextEos));
  EXPECT_EQ(TokenizeInstruction(std::string(100, 'x'), 32).size(), 32u);
  EXPECT_EQ(TokenizeInstruction(std::string(100, 'x'), 32).back(), kTextEos);
}

TEST(TokenizeInstructionTest, UsesUnsignedByteIds) {
  // "é" is two UTF-8 bytes, 0xC3 0xA9.
  EXPECT_THAT(TokenizeInstruction("\xC3\xA9", 4),
              ElementsAre(kTextBos, 195, 169, kTextEos));
}

}  // namespace
}  // namespace gcvla

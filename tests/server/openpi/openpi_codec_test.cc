// The openpi codec: the strict msgpack reader, NumPy arrays, mapping files
// (the shipped LIBERO and ALOHA ones against the models they fit), the
// observation decoder's every refusal and the answer and metadata maps.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <limits>
#include <sstream>

#include "absl/strings/match.h"
#include "server/model_info.h"
#include "server/openpi/ndarray.h"
#include "server/openpi/observation_decoder.h"
#include "server/openpi/openpi_answer.h"
#include "tests/server/openpi/msgpack_builder.h"

namespace gcvla::openpi {
namespace {

using ::testing::HasSubstr;
using testing::MsgpackValue;
using testing::NdArray;

MATCHER_P(StartsWithText, prefix, "") {
  return absl::StartsWith(absl::string_view(arg), prefix);
}

std::string SourceFile(const std::string& path) {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/" + path);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

v1::ModelInfo InfoOf(const std::string& config_name) {
  absl::StatusOr<ModelConfig> config =
      ModelConfig::FromJson(SourceFile("models/configs/" + config_name));
  EXPECT_TRUE(config.ok()) << config.status();
  v1::ModelInfo info = MakeModelInfo(*config, "sha256:" + std::string(64, 'a'),
                                     "{}", RequestLimits());
  info.set_model_name(config_name);
  info.set_model_version(1);
  return info;
}

OpenpiMapping ShippedMapping(const std::string& name) {
  const std::string path =
      std::string(GCVLA_SOURCE_DIR) + "/deploy/openpi/" + name;
  absl::StatusOr<OpenpiMapping> m = OpenpiMapping::Load(path);
  EXPECT_TRUE(m.ok()) << m.status();
  return *m;
}

ObservationDecoder LiberoDecoder() {
  absl::StatusOr<ObservationDecoder> d = ObservationDecoder::Create(
      ShippedMapping("libero.json"), InfoOf("tiny.json"), {});
  EXPECT_TRUE(d.ok()) << d.status();
  return *d;
}

ObservationDecoder AlohaDecoder() {
  absl::StatusOr<ObservationDecoder> d = ObservationDecoder::Create(
      ShippedMapping("aloha.json"), InfoOf("small.json"), {});
  EXPECT_TRUE(d.ok()) << d.status();
  return *d;
}

absl::Status DecodeError(const ObservationDecoder& d, const MsgpackValue& v) {
  return d.Decode(testing::Pack(v)).status();
}

// ---- The msgpack reader's limits ------------------------------------------

MsgpackValue Nested(int depth) {
  MsgpackValue v = MsgpackValue::Int(1);
  for (int k = 0; k < depth; ++k) v = MsgpackValue::List({v});
  return v;
}

TEST(MsgpackReaderTest, NestingDepthEightIsAcceptedNineIsNot) {
  EXPECT_TRUE(ReadMsgpack(testing::Pack(Nested(8)), {}).ok());
  const absl::Status nine = ReadMsgpack(testing::Pack(Nested(9)), {}).status();
  EXPECT_EQ(nine.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(nine.message(), HasSubstr("nested deeper than 8"));
}

TEST(MsgpackReaderTest, MapListAndStrLimits) {
  MsgpackValue map = MsgpackValue::Map();
  for (int k = 0; k < 257; ++k)
    map.Set("k" + std::to_string(k), MsgpackValue::Int(k));
  EXPECT_THAT(ReadMsgpack(testing::Pack(map), {}).status().message(),
              HasSubstr("map's entry count exceeds the limit of 256"));
  map.Erase("k0");
  EXPECT_TRUE(ReadMsgpack(testing::Pack(map), {}).ok());
  std::vector<MsgpackValue> items(4097, MsgpackValue::Int(0));
  EXPECT_THAT(ReadMsgpack(testing::Pack(MsgpackValue::List(items)), {})
                  .status()
                  .message(),
              HasSubstr("list's length exceeds the limit of 4096"));
  EXPECT_THAT(
      ReadMsgpack(
          testing::Pack(MsgpackValue::Str(std::string((64 << 10) + 1, 'x'))),
          {})
          .status()
          .message(),
      HasSubstr("str's byte count exceeds the limit of 65536"));
}

// Each limit is found on the bytes, before msgpack allocates for them, and
// its error names where: map keys from the top joined by "/", list indices.
TEST(MsgpackReaderTest, LimitErrorsNameTheKeyAtFault) {
  const auto message = [](const MsgpackValue& v) {
    return std::string(
        ReadMsgpack(testing::Pack(v), {}, "observation").status().message());
  };
  MsgpackValue obs = testing::LiberoObservation();
  obs.Set("prompt", MsgpackValue::Str(std::string((64 << 10) + 1, 'x')));
  EXPECT_EQ(message(obs),
            "observation: prompt: a str's byte count exceeds the limit of "
            "65536");
  obs = testing::LiberoObservation();
  obs.Set("extra", MsgpackValue::List(
                       std::vector<MsgpackValue>(4097, MsgpackValue::Int(0))));
  EXPECT_EQ(message(obs),
            "observation: extra: a list's length exceeds the limit of 4096");
  MsgpackValue big = MsgpackValue::Map();
  for (int k = 0; k < 257; ++k)
    big.Set("k" + std::to_string(k), MsgpackValue::Int(k));
  MsgpackValue images = MsgpackValue::Map();
  images.Set("cam_high", big);
  obs.Set("extra", MsgpackValue::Int(1)).Set("images", images);
  EXPECT_EQ(message(obs),
            "observation: images/cam_high: a map's entry count exceeds the "
            "limit of 256");
  obs.Set("images", MsgpackValue::Int(1))
      .Set("deep", MsgpackValue::List({Nested(8)}));
  EXPECT_THAT(message(obs), HasSubstr("observation: deep[0][0][0][0][0][0]"
                                      "[0]: nested deeper than 8"));
  // An ext in a list inside a map, and a key over the str limit.
  const std::string ext_in_list =
      std::string("\x81\xa1k\x92\x01\xd4\x01\x00", 8);
  EXPECT_EQ(ReadMsgpack(ext_in_list, {}, "observation").status().message(),
            "observation: k[1]: msgpack ext types are not accepted");
  MsgpackValue long_key = MsgpackValue::Map();
  long_key.Set(std::string((64 << 10) + 1, 'y'), MsgpackValue::Int(1));
  EXPECT_THAT(message(long_key), HasSubstr("observation: (a key): a str's"));
}

TEST(MsgpackReaderTest, ExtTypesTruncationAndTrailingBytesAreRefused) {
  for (const std::string& ext :
       {std::string("\xd4\x01\x00", 3), std::string("\xc7\x00\x01", 3)}) {
    EXPECT_THAT(ReadMsgpack(ext, {}).status().message(),
                HasSubstr("ext types are not accepted"));
  }
  const std::string whole = testing::Pack(testing::LiberoObservation());
  EXPECT_THAT(
      ReadMsgpack(whole.substr(0, whole.size() - 5), {}).status().message(),
      HasSubstr("truncated"));
  EXPECT_THAT(ReadMsgpack(whole + "\x01", {}).status().message(),
              HasSubstr("1 bytes after the first msgpack value"));
  EXPECT_THAT(ReadMsgpack("\xc1", {}).status().message(),
              HasSubstr("not msgpack"));
}

// ---- NumPy arrays ----------------------------------------------------------

TEST(NdArrayTest, ChecksDtypeDimsAndByteCount) {
  // The handle references the bytes: they live as long as it.
  const std::string ok_bytes =
      testing::Pack(NdArray("<f4", {2, 3}, std::string(24, '\0')));
  const msgpack::object_handle ok = *ReadMsgpack(ok_bytes, {});
  absl::StatusOr<NdArrayView> view = ReadNdArray(ok.get(), "k", {DType::kF4});
  ASSERT_TRUE(view.ok()) << view.status();
  EXPECT_EQ(view->num_items(), 6);
  struct Case {
    MsgpackValue value;
    const char* message;
  };
  const Case cases[] = {
      {NdArray("<f4", {2, 3}, std::string(23, '\0')),
       "\"data\" holds 23 bytes; shape [2, 3] of <f4 needs 24"},
      {NdArray("<i2", {2}, std::string(4, '\0')),
       "dtype \"<i2\" is not allowed (allowed: <f4)"},
      {NdArray(">f4", {2}, std::string(8, '\0')), "is not allowed"},
      {NdArray("<f4", {1, 1, 1, 1, 1}, std::string(4, '\0')),
       "at most 4 dims are accepted, got 5"},
      {NdArray("<f4", {int64_t{1} << 40, int64_t{1} << 40}, ""),
       "byte count overflows"},
      {NdArray("<f4", {-1}, ""), "shape[0] must be an int"},
      {MsgpackValue::Str("abc"), "expected a NumPy array"},
  };
  for (const Case& c : cases) {
    const std::string bytes = testing::Pack(c.value);
    const msgpack::object_handle h = *ReadMsgpack(bytes, {});
    const absl::Status s = ReadNdArray(h.get(), "k", {DType::kF4}).status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(s.message(), StartsWithText("k: "));
    EXPECT_THAT(s.message(), HasSubstr(c.message));
  }
}

TEST(NdArrayTest, DataMustBeBinAndTheMarkerTrue) {
  MsgpackValue str_data = NdArray("<f4", {1}, std::string(4, '\0'));
  str_data.map[1].second = MsgpackValue::Str(std::string(4, 'a'));
  MsgpackValue false_marker = NdArray("<f4", {1}, std::string(4, '\0'));
  false_marker.map[0].second = MsgpackValue::Bool(false);
  for (const MsgpackValue& v : {str_data, false_marker}) {
    const std::string bytes = testing::Pack(v);
    const msgpack::object_handle h = *ReadMsgpack(bytes, {});
    EXPECT_FALSE(ReadNdArray(h.get(), "k", {DType::kF4}).ok());
  }
}

TEST(NdArrayTest, StrKeysAreAcceptedLikeBinKeys) {
  const std::string bytes =
      testing::Pack(NdArray("|u1", {3}, "abc", /*bin_keys=*/false));
  const msgpack::object_handle h = *ReadMsgpack(bytes, {});
  absl::StatusOr<NdArrayView> view = ReadNdArray(h.get(), "k", {DType::kU1});
  ASSERT_TRUE(view.ok()) << view.status();
  EXPECT_EQ(view->data, "abc");
}

// ---- Mapping files ---------------------------------------------------------

TEST(OpenpiMappingTest, ShippedMappingsFitTheirModels) {
  const v1::ModelInfo tiny = InfoOf("tiny.json");
  const OpenpiMapping libero = ShippedMapping("libero.json");
  EXPECT_TRUE(libero.Check(tiny).ok()) << libero.Check(tiny);
  EXPECT_EQ(libero.name(), "libero");
  EXPECT_THAT(libero.ActionDims(tiny),
              ::testing::ElementsAre(0, 1, 2, 3, 4, 5, 6));
  const OpenpiMapping aloha = ShippedMapping("aloha.json");
  for (const char* model : {"small.json", "base.json"}) {
    EXPECT_TRUE(aloha.Check(InfoOf(model)).ok()) << aloha.Check(InfoOf(model));
  }
  EXPECT_EQ(aloha.ActionDims(InfoOf("small.json")).size(), 14u);
  // ALOHA's 14-value state does not fit the tiny model's 8: refused at
  // the first observation, naming the key.
  absl::StatusOr<ObservationDecoder> on_tiny =
      ObservationDecoder::Create(aloha, tiny, {});
  ASSERT_TRUE(on_tiny.ok()) << on_tiny.status();
  EXPECT_THAT(on_tiny->Decode(testing::Pack(testing::AlohaObservation()))
                  .status()
                  .message(),
              StartsWithText("state: expected 8 values, got 14"));
}

TEST(OpenpiMappingTest, CheckRefusesAMappingTheModelCannotServe) {
  const v1::ModelInfo tiny = InfoOf("tiny.json");
  struct Case {
    const char* json;
    const char* field;
  };
  const Case cases[] = {
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head"}],
           "state":{"key":"s","index":[0,1,2,3,4,5,6,7,8]}})",
       "m.json: state.index: 9 entries, more than the model's state_dim 8"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head"}],
           "state":{"key":"s"},"actions":{"dims":[0,32]}})",
       "m.json: actions.dims[1]: 32 is outside the transport row of 32 dims"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head"}],
           "state":{"key":"s","index":[0,1]}})",
       "m.json: state.pad_value: needed"},
  };
  for (const Case& c : cases) {
    absl::StatusOr<OpenpiMapping> m = OpenpiMapping::Parse(c.json, "m.json");
    ASSERT_TRUE(m.ok()) << m.status();
    const absl::Status s = m->Check(tiny);
    EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_THAT(s.message(), StartsWithText(c.field));
  }
}

TEST(OpenpiMappingTest, ParseNamesTheFileAndTheField) {
  struct Case {
    const char* json;
    const char* message;
  };
  const Case cases[] = {
      {"{", "m.json: (file): not valid JSON"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"eye"}],
           "state":{"key":"s"}})",
       "m.json: images[0].slot: must be head, wrist_left or wrist_right"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head"},
           {"key":"j","slot":"head"}],"state":{"key":"s"}})",
       "m.json: images[1].slot: names a slot an earlier image has"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head",
           "layout":"whc"}],"state":{"key":"s"}})",
       "m.json: images[0].layout: must be hwc or chw"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"slot":"head"}],
           "state":{"key":"s"}})",
       "m.json: images[0].key: is required"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head"}],
           "state":{"key":"s","index":[0,-1]}})",
       "m.json: state.index[1]: must be an int"},
      {R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head"}],
           "state":{"key":"s"},"extra":1})",
       "m.json: (top level).extra: unknown field"},
      {R"({"prompt":{"key":"p"},"images":[{"key":"i","slot":"head"}],
           "state":{"key":"s"}})",
       "m.json: name: must be a string"},
      {R"({"name":"x","prompt":{"key":7},"images":[{"key":"i","slot":"head"}],
           "state":{"key":"s"}})",
       "m.json: prompt.key: must be a string or a list"},
  };
  for (const Case& c : cases) {
    const absl::Status s = OpenpiMapping::Parse(c.json, "m.json").status();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(s.message(), StartsWithText(c.message)) << c.json;
  }
  EXPECT_THAT(OpenpiMapping::Load("/nonexistent/m.json").status().message(),
              StartsWithText("/nonexistent/m.json: "));
}

// ---- Observations ----------------------------------------------------------

TEST(ObservationDecoderTest, LiberoObservationBecomesTheGrpcObservation) {
  const ObservationDecoder d = LiberoDecoder();
  absl::StatusOr<OpenpiObservation> obs =
      d.Decode(testing::Pack(testing::LiberoObservation(32, 24)));
  ASSERT_TRUE(obs.ok()) << obs.status();
  const v1::Observation& o = obs->observation;
  ASSERT_EQ(o.images_size(), 2);
  EXPECT_EQ(o.images(0).slot(), v1::CAMERA_SLOT_HEAD);
  EXPECT_EQ(o.images(0).encoding(), v1::IMAGE_ENCODING_RGB8);
  EXPECT_EQ(o.images(0).width(), 24u);
  EXPECT_EQ(o.images(0).height(), 32u);
  EXPECT_EQ(o.images(0).data(), testing::HwcPixels(32, 24, 1));
  EXPECT_EQ(o.images(1).slot(), v1::CAMERA_SLOT_WRIST_LEFT);
  EXPECT_EQ(o.images(1).data(), testing::HwcPixels(32, 24, 2));
  EXPECT_THAT(o.state(), ::testing::ElementsAre(0.1f, -0.2f, 0.3f, -0.4f, 0.5f,
                                                -0.6f, 0.7f, -0.8f));
  EXPECT_EQ(o.instruction(), "put the bowl on the plate");
  EXPECT_FALSE(obs->reset);
  EXPECT_FALSE(obs->episode_id.has_value());
}

TEST(ObservationDecoderTest, OptionalImageDefaultPromptAndUnknownKeys) {
  MsgpackValue v = testing::LiberoObservation();
  v.Erase("observation/wrist_image").Erase("prompt");
  v.Set("extra/unused", MsgpackValue::Str("ignored"));
  absl::StatusOr<OpenpiObservation> obs =
      LiberoDecoder().Decode(testing::Pack(v));
  ASSERT_TRUE(obs.ok()) << obs.status();
  EXPECT_EQ(obs->observation.images_size(), 1);
  EXPECT_EQ(obs->observation.instruction(), "");
}

TEST(ObservationDecoderTest, StateAsAListOrFloat64AndPadded) {
  MsgpackValue v = testing::LiberoObservation();
  std::vector<MsgpackValue> list;
  for (int k = 0; k < 8; ++k) list.push_back(MsgpackValue::Float(0.25 * k));
  v.Set("observation/state", MsgpackValue::List(list));
  absl::StatusOr<OpenpiObservation> obs =
      LiberoDecoder().Decode(testing::Pack(v));
  ASSERT_TRUE(obs.ok()) << obs.status();
  EXPECT_FLOAT_EQ(obs->observation.state(7), 1.75f);
  std::string f8(8 * 10, '\0');
  const double ten[10] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10};
  std::memcpy(f8.data(), ten, f8.size());
  v.Set("observation/state", NdArray("<f8", {10}, f8));  // index takes 0..7
  obs = LiberoDecoder().Decode(testing::Pack(v));
  ASSERT_TRUE(obs.ok()) << obs.status();
  EXPECT_THAT(obs->observation.state(),
              ::testing::ElementsAre(1, 2, 3, 4, 5, 6, 7, 8));
}

TEST(ObservationDecoderTest, EveryBadInputNamesItsKey) {
  const ObservationDecoder d = LiberoDecoder();
  struct Case {
    MsgpackValue value;
    const char* message;
  };
  std::vector<Case> cases;
  auto with = [](const char* key, MsgpackValue value) {
    MsgpackValue v = testing::LiberoObservation();
    v.Set(key, std::move(value));
    return v;
  };
  cases.push_back(
      {with("observation/state", NdArray("<i2", {8}, std::string(16, '\0'))),
       "observation/state: dtype \"<i2\" is not allowed (allowed: "
       "<f4, <f8)"});
  cases.push_back({with("observation/state", testing::Float32Array({1, 2, 3})),
                   "observation/state: the mapping's state.index[3] = 3 is "
                   "outside the 3 values sent"});
  cases.push_back(
      {with("observation/state",
            testing::Float32Array(
                {1, 2, 3, 4, 5, 6, 7, std::numeric_limits<float>::infinity()})),
       "observation/state: state value 7 is not finite"});
  cases.push_back(
      {with("observation/state", MsgpackValue::List({MsgpackValue::Str("a")})),
       "observation/state[0]: expected a number"});
  cases.push_back(
      {with("observation/state", NdArray("<f4", {2, 4}, std::string(32, '\0'))),
       "observation/state: expected a 1-D array"});
  cases.push_back(
      {with("observation/image",
            NdArray("<f4", {2, 2, 3}, std::string(48, '\0'))),
       "observation/image: dtype \"<f4\" is not allowed (allowed: |u1)"});
  cases.push_back({with("observation/image",
                        NdArray("|u1", {4, 4, 4}, std::string(64, '\0'))),
                   "observation/image: expected shape [H, W, 3] (layout hwc)"});
  cases.push_back({with("observation/image", NdArray("|u1", {0, 4, 3}, "")),
                   "observation/image: height and width must be 1..65535"});
  cases.push_back({with("observation/image",
                        NdArray("|u1", {4, 4, 3}, std::string(47, '\0'))),
                   "observation/image: \"data\" holds 47 bytes"});
  cases.push_back(
      {with("prompt", MsgpackValue::Int(3)), "prompt: expected a str"});
  cases.push_back(
      {with("reset", MsgpackValue::Str("yes")), "reset: expected a bool"});
  cases.push_back({with("episode_id", MsgpackValue::Str("")),
                   "episode_id: must be 1..128 bytes"});
  cases.push_back({with("episode_id", MsgpackValue::Str(std::string(129, 'e'))),
                   "episode_id: must be 1..128 bytes, got 129"});
  cases.push_back(
      {with("episode_id", MsgpackValue::Int(5)), "episode_id: expected a str"});
  MsgpackValue no_image = testing::LiberoObservation();
  no_image.Erase("observation/image");
  cases.push_back(
      {no_image, "observation/image: missing (the mapping's head camera"});
  MsgpackValue no_state = testing::LiberoObservation();
  no_state.Erase("observation/state");
  cases.push_back({no_state, "observation/state: missing (required)"});
  cases.push_back(
      {MsgpackValue::List({}), "observation: expected a map, got a list"});
  for (const Case& c : cases) {
    const absl::Status s = DecodeError(d, c.value);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << c.message;
    EXPECT_THAT(s.message(), StartsWithText(c.message));
  }
}

TEST(ObservationDecoderTest, ReservedKeys) {
  MsgpackValue v = testing::LiberoObservation();
  v.Set("reset", MsgpackValue::Bool(true));
  v.Set("episode_id", MsgpackValue::Str("ep-7"));
  absl::StatusOr<OpenpiObservation> obs =
      LiberoDecoder().Decode(testing::Pack(v));
  ASSERT_TRUE(obs.ok()) << obs.status();
  EXPECT_TRUE(obs->reset);
  EXPECT_EQ(obs->episode_id, "ep-7");
}

TEST(ObservationDecoderTest, AlohaChwEqualsTheSameImagesSentHwc) {
  absl::StatusOr<OpenpiObservation> chw =
      AlohaDecoder().Decode(testing::Pack(testing::AlohaObservation(24, 32)));
  ASSERT_TRUE(chw.ok()) << chw.status();
  ASSERT_EQ(chw->observation.images_size(), 3);
  EXPECT_EQ(chw->observation.state_size(), 14);
  // The same cameras as H x W x 3 through an HWC mapping of the same keys.
  absl::StatusOr<OpenpiMapping> hwc_mapping = OpenpiMapping::Parse(
      R"({"name":"aloha_hwc","prompt":{"key":"prompt"},"state":{"key":"state"},
          "images":[{"key":["images","cam_high"],"slot":"head"},
                    {"key":["images","cam_left_wrist"],"slot":"wrist_left"},
                    {"key":["images","cam_right_wrist"],"slot":"wrist_right"}]})",
      "hwc.json");
  ASSERT_TRUE(hwc_mapping.ok()) << hwc_mapping.status();
  absl::StatusOr<ObservationDecoder> hwc_decoder =
      ObservationDecoder::Create(*hwc_mapping, InfoOf("small.json"), {});
  ASSERT_TRUE(hwc_decoder.ok()) << hwc_decoder.status();
  MsgpackValue hwc = testing::AlohaObservation(24, 32);
  MsgpackValue& images = hwc.map[0].second;
  for (int k = 0; k < 3; ++k) {
    images.map[k].second =
        NdArray("|u1", {24, 32, 3}, testing::HwcPixels(24, 32, k + 1));
  }
  absl::StatusOr<OpenpiObservation> same =
      hwc_decoder->Decode(testing::Pack(hwc));
  ASSERT_TRUE(same.ok()) << same.status();
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(chw->observation.images(k).data(),
              same->observation.images(k).data());
    EXPECT_EQ(chw->observation.images(k).width(), 32u);
    EXPECT_EQ(chw->observation.images(k).height(), 24u);
  }
  // A CHW mapping given an H x W x 3 array says which layout it expects.
  const absl::Status wrong = AlohaDecoder().Decode(testing::Pack(hwc)).status();
  EXPECT_THAT(
      wrong.message(),
      StartsWithText("images/cam_high: expected shape [3, H, W] (layout chw)"));
}

TEST(ObservationDecoderTest, DecoderMessagesAreRestatedWithTheKey) {
  const ObservationDecoder d = LiberoDecoder();
  EXPECT_EQ(d.NameKeyIn("observation.state[3]: too large"),
            "observation/state: observation.state[3]: too large");
  EXPECT_EQ(
      d.NameKeyIn("observation.images[1] (wrist_left): too wide"),
      "observation/wrist_image: observation.images[1] (wrist_left): too wide");
  EXPECT_EQ(d.NameKeyIn("observation.instruction: long"),
            "prompt: observation.instruction: long");
  EXPECT_EQ(d.NameKeyIn("episode_id: bad"), "episode_id: bad");
}

// ---- Answers ---------------------------------------------------------------

TEST(OpenpiAnswerTest, ActionsAreTheChunksColumnsAsFloat32) {
  v1::ActResponse r;
  r.set_episode_id("ep");
  r.set_step(3);
  r.mutable_actions()->set_horizon(2);
  r.mutable_actions()->set_action_dim(4);
  for (int k = 0; k < 8; ++k) r.mutable_actions()->add_values(0.5f * k + 0.1f);
  r.mutable_timing()->set_total_us(1500);
  r.mutable_timing()->set_batch_size(3);
  r.mutable_model()->set_name("tiny");
  r.mutable_model()->set_version(2);
  r.set_model_fingerprint("sha256:f");
  r.mutable_gcrf()->set_intervened(true);
  absl::StatusOr<std::string> bytes = EncodeAnswer(r, {3, 1});
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  absl::StatusOr<msgpack::object_handle> h = ReadMsgpack(*bytes, {});
  ASSERT_TRUE(h.ok()) << h.status();
  const msgpack::object& root = h->get();
  absl::StatusOr<NdArrayView> a =
      ReadNdArray(*FindKey(root, "actions"), "actions", {DType::kF4});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_THAT(a->shape, ::testing::ElementsAre(2, 2));
  EXPECT_EQ(a->Item(0), r.actions().values(3));
  EXPECT_EQ(a->Item(1), r.actions().values(1));
  EXPECT_EQ(a->Item(2), r.actions().values(7));
  EXPECT_EQ(a->Item(3), r.actions().values(5));
  const msgpack::object* timing = FindKey(root, "server_timing");
  EXPECT_DOUBLE_EQ(FindKey(*timing, "infer_ms")->via.f64, 1.5);
  EXPECT_EQ(FindKey(*timing, "batch_size")->via.u64, 3u);
  EXPECT_EQ(FindKey(root, "step")->via.u64, 3u);
  EXPECT_EQ(BytesOf(*FindKey(*FindKey(root, "model"), "name")), "tiny");
  EXPECT_TRUE(FindKey(*FindKey(root, "gcrf"), "intervened")->via.boolean);
  EXPECT_EQ(EncodeAnswer(r, {4}).status().code(), absl::StatusCode::kInternal);
}

TEST(OpenpiAnswerTest, Metadata) {
  const v1::ModelInfo tiny = InfoOf("tiny.json");
  const std::string bytes =
      EncodeMetadata(tiny, {0, 6, 9}, "libero", "openpi-x-1");
  absl::StatusOr<msgpack::object_handle> h = ReadMsgpack(bytes, {});
  ASSERT_TRUE(h.ok()) << h.status();
  const msgpack::object& m = h->get();
  EXPECT_EQ(BytesOf(*FindKey(m, "server")), "gcvla-serve");
  EXPECT_EQ(BytesOf(*FindKey(m, "protocol")), "openpi-websocket");
  EXPECT_EQ(BytesOf(*FindKey(m, "mapping")), "libero");
  EXPECT_EQ(BytesOf(*FindKey(m, "episode_id")), "openpi-x-1");
  EXPECT_EQ(FindKey(m, "action_horizon")->via.u64, tiny.action_horizon());
  EXPECT_EQ(FindKey(m, "state_dim")->via.u64, 8u);
  const msgpack::object* names = FindKey(m, "action_dim_names");
  ASSERT_EQ(names->via.array.size, 3u);
  EXPECT_EQ(BytesOf(names->via.array.ptr[0]), "dx");
  EXPECT_EQ(BytesOf(names->via.array.ptr[1]), "gripper");
  EXPECT_EQ(BytesOf(names->via.array.ptr[2]), "dim9");
}

}  // namespace
}  // namespace gcvla::openpi

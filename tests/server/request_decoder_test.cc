// Tests for RequestDecoder: a good request becomes the expected ActInput, and
// each validation rule refuses with its own code and message.
#include "server/request_decoder.h"

#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/server_test_util.h"
#include "tests/testing/episode_state_read_counts.h"

namespace gcvla {
namespace {

using ::gcvla::testing_util::Encode;
using ::gcvla::testing_util::EncodedImage;
using ::gcvla::testing_util::kFingerprint;
using ::gcvla::testing_util::kOtherFingerprint;
using ::gcvla::testing_util::PatternRgb;
using ::gcvla::testing_util::Rgb8Image;
using ::gcvla::testing_util::ScopedEpisodeStateReadCounts;
using ::gcvla::testing_util::TinyConfig;
using ::testing::ElementsAre;
using ::testing::ElementsAreArray;
using ::testing::HasSubstr;
using ::testing::Not;

const std::vector<float> kState = {0.5f,  -1.f,  2.f,  0.f,
                                   3.25f, 1e-3f, -7.f, 9.f};

// What the model hands on after step - 1 (tiny: h_flow 32 floats, the
// previous chunk 10 x 7).
FlowHistory History(int64_t step, float h_flow = 0.f) {
  std::vector<float> chunk;
  for (int i = 0; i < 70; ++i) chunk.push_back(0.01f * i);
  return {step, std::vector<float>(32, h_flow), chunk};
}

// Head as raw RGB8 at the model size, wrist_right as a 64x32 PNG; no
// wrist_left, no episode state, default options.
v1::ActRequest GoodRequest() {
  v1::ActRequest request;
  request.set_episode_id("ep-1");
  v1::Observation* obs = request.mutable_observation();
  obs->set_instruction("pick up the cube");
  *obs->add_images() =
      Rgb8Image(v1::CAMERA_SLOT_HEAD, 32, 32, PatternRgb(32, 32));
  *obs->add_images() =
      EncodedImage(v1::CAMERA_SLOT_WRIST_RIGHT, v1::IMAGE_ENCODING_PNG,
                   Encode(PatternRgb(64, 32), 64, 32, ".png"));
  for (float v : kState) obs->add_state(v);
  return request;
}

class RequestDecoderTest : public ::testing::Test {
 protected:
  RequestDecoder decoder_ =
      *RequestDecoder::Create(TinyConfig(), kFingerprint, RequestLimits());

  // Decodes GoodRequest() after `edit` and expects the given refusal.
  void ExpectRefused(const std::function<void(v1::ActRequest*)>& edit,
                     absl::StatusCode code, const std::string& message) {
    v1::ActRequest request = GoodRequest();
    edit(&request);
    absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(request);
    ASSERT_FALSE(decoded.ok());
    EXPECT_EQ(decoded.status().code(), code) << decoded.status();
    EXPECT_THAT(decoded.status().message(), HasSubstr(message));
  }
  void ExpectInvalid(const std::function<void(v1::ActRequest*)>& edit,
                     const std::string& message) {
    ExpectRefused(edit, absl::StatusCode::kInvalidArgument, message);
  }
};

TEST_F(RequestDecoderTest, GoodRequestDecodesToTheExpectedActInput) {
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(GoodRequest());
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  const ActInput& input = decoded->input;
  EXPECT_THAT(input.view_present, ElementsAre(true, false, true));
  EXPECT_EQ(input.images[0], PatternRgb(32, 32));
  EXPECT_TRUE(input.images[1].empty());
  EXPECT_EQ(input.images[2].size(), 3072u);
  EXPECT_EQ(input.text_tokens, TokenizeInstruction("pick up the cube", 32));
  EXPECT_EQ(input.text_tokens.size(), 32u);
  EXPECT_EQ(input.text_tokens[1], 'p');
  EXPECT_THAT(input.state, ElementsAreArray(kState));
  EXPECT_EQ(input.history.step, 0);
  EXPECT_TRUE(input.history.h_flow.empty());
  EXPECT_EQ(input.options.gcrf_mode, GcrfMode::kRouter);
  EXPECT_EQ(input.options.placement, ResidualPlacement::kAllSteps);
  EXPECT_EQ(input.options.reader_mode, ReaderMode::kFull);
  EXPECT_EQ(decoded->episode_id, "ep-1");
  EXPECT_EQ(decoded->step, 0);
  EXPECT_EQ(decoded->diagnostics, v1::DIAGNOSTICS_LEVEL_SUMMARY);
  EXPECT_EQ(decoded->priority, 1);
  // Unset seed: DefaultSeed("ep-1", 0), pinned in episode_state_codec_test.
  EXPECT_EQ(decoded->seed, 2327586027905488466ull);
  EXPECT_EQ(input.options.seed, 2327586027905488466ull);
}

TEST_F(RequestDecoderTest, ExplicitOptionsAndPriorityAreMapped) {
  v1::ActRequest request = GoodRequest();
  v1::ActOptions* options = request.mutable_options();
  options->set_seed(0);  // explicitly zero is still explicit
  options->set_gcrf_mode(v1::GCRF_MODE_OFF);
  options->set_placement(v1::RESIDUAL_PLACEMENT_TERMINAL_IMPULSE);
  options->set_reader_mode(v1::READER_MODE_WRIST_SLOTS_ONLY);
  options->set_diagnostics(v1::DIAGNOSTICS_LEVEL_FULL);
  request.set_priority(v1::PRIORITY_HIGH);
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(request);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->seed, 0u);
  EXPECT_EQ(decoded->input.options.seed, 0u);
  EXPECT_EQ(decoded->input.options.gcrf_mode, GcrfMode::kOff);
  EXPECT_EQ(decoded->input.options.placement,
            ResidualPlacement::kTerminalImpulse);
  EXPECT_EQ(decoded->input.options.reader_mode, ReaderMode::kWristSlotsOnly);
  EXPECT_EQ(decoded->diagnostics, v1::DIAGNOSTICS_LEVEL_FULL);
  EXPECT_EQ(decoded->priority, 0);
}

TEST_F(RequestDecoderTest, EpisodeStateSetsStepHistoryAndDefaultSeed) {
  const FlowHistory previous = History(3, 0.125f);
  v1::ActRequest request = GoodRequest();
  request.mutable_state()->set_blob(decoder_.codec().Encode(previous, "ep-1"));
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(request);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 3);
  EXPECT_EQ(decoded->input.history.step, 3);
  EXPECT_EQ(decoded->input.history.h_flow, previous.h_flow);
  EXPECT_EQ(decoded->input.history.previous_chunk, previous.previous_chunk);
  EXPECT_EQ(decoded->seed, DefaultSeed("ep-1", 3));
  EXPECT_NE(decoded->seed, DefaultSeed("ep-1", 0));
}

TEST_F(RequestDecoderTest, AcceptsMultiByteUtf8Instruction) {
  v1::ActRequest request = GoodRequest();
  request.mutable_observation()->set_instruction(
      "gr\xC3\xBC\xC3\x9F"
      "e \xF0\x9F\xA4\x96");
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(request);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->input.text_tokens[3], 0xC3);
}

TEST_F(RequestDecoderTest, RefusesWrongRgb8ByteCount) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->mutable_images(0)->set_data(
            std::string(100, 0));
      },
      "observation.images[0] (head): RGB8 data has 100 bytes, expected 3072 "
      "for 32x32");
}

TEST_F(RequestDecoderTest, RefusesUndecodableImage) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        *r->mutable_observation()->add_images() =
            EncodedImage(v1::CAMERA_SLOT_WRIST_LEFT, v1::IMAGE_ENCODING_JPEG,
                         "\xff\xd8 not really a jpeg");
      },
      "observation.images[2] (wrist_left): JPEG data could not be decoded");
}

TEST_F(RequestDecoderTest, RefusesZeroImageDimensions) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        *r->mutable_observation()->mutable_images(0) =
            Rgb8Image(v1::CAMERA_SLOT_HEAD, 0, 0, {});
      },
      "observation.images[0] (head): RGB8 needs width and height, got 0x0");
}

TEST_F(RequestDecoderTest, RefusesOversizedImageDimensions) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        *r->mutable_observation()->mutable_images(0) = Rgb8Image(
            v1::CAMERA_SLOT_HEAD, 1, 5000, std::vector<uint8_t>(5000 * 3));
      },
      "observation.images[0] (head): image is 1x5000, larger than the limit "
      "of 4096x4096");
}

TEST_F(RequestDecoderTest, RefusesDuplicateSlot) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->mutable_images(1)->set_slot(
            v1::CAMERA_SLOT_HEAD);
      },
      "observation.images[1] (head): slot already given by "
      "observation.images[0]");
}

TEST_F(RequestDecoderTest, RefusesUnspecifiedSlot) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->mutable_images(1)->set_slot(
            v1::CAMERA_SLOT_UNSPECIFIED);
      },
      "observation.images[1]: unknown camera slot 0");
}

TEST_F(RequestDecoderTest, RefusesOutOfRangeSlot) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->mutable_images(0)->set_slot(
            static_cast<v1::CameraSlot>(4));
      },
      "observation.images[0]: unknown camera slot 4");
}

TEST_F(RequestDecoderTest, RefusesRequestWithoutAnyView) {
  ExpectInvalid(
      [](v1::ActRequest* r) { r->mutable_observation()->clear_images(); },
      "observation.images: at least one camera view is required");
}

TEST_F(RequestDecoderTest, RefusesUnknownImageEncoding) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->mutable_images(1)->set_encoding(
            static_cast<v1::ImageEncoding>(7));
      },
      "observation.images[1] (wrist_right): unknown image encoding 7");
}

TEST_F(RequestDecoderTest, RefusesWrongStateLength) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->mutable_state()->RemoveLast();
      },
      "observation.state: has 7 values, expected state_dim=8");
}

TEST_F(RequestDecoderTest, RefusesNanStateNamingTheIndex) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->set_state(3, std::nanf(""));
      },
      "observation.state[3]: is nan; state must be finite");
}

TEST_F(RequestDecoderTest, RefusesInfStateNamingTheIndex) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->set_state(
            5, -std::numeric_limits<float>::infinity());
      },
      "observation.state[5]: is -inf; state must be finite");
}

TEST_F(RequestDecoderTest, RefusesInstructionOverTheByteLimit) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->set_instruction(std::string(1025, 'a'));
      },
      "observation.instruction: has 1025 bytes, more than the limit of 1024");
}

TEST_F(RequestDecoderTest, AcceptsInstructionAtTheByteLimit) {
  v1::ActRequest request = GoodRequest();
  request.mutable_observation()->set_instruction(std::string(1024, 'a'));
  EXPECT_TRUE(decoder_.Decode(request).ok());
}

TEST_F(RequestDecoderTest, RefusesInvalidUtf8Instruction) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->set_instruction("ok \xC3\x28");
      },
      "observation.instruction: not valid UTF-8 at byte 3");
}

TEST_F(RequestDecoderTest, RefusesOverlongUtf8Instruction) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->set_instruction(std::string("a\xC0\x80", 3));
      },
      "observation.instruction: not valid UTF-8 at byte 1");
}

TEST_F(RequestDecoderTest, RefusesUtf8Surrogate) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->set_instruction("ab\xED\xA0\x80");
      },
      "observation.instruction: not valid UTF-8 at byte 2");
}

TEST_F(RequestDecoderTest, RefusesTruncatedUtf8Sequence) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->set_instruction("robot \xF0\x9F\xA4");
      },
      "observation.instruction: not valid UTF-8 at byte 6");
}

TEST_F(RequestDecoderTest, RefusesEmptyEpisodeId) {
  ExpectInvalid([](v1::ActRequest* r) { r->clear_episode_id(); },
                "episode_id: must be 1..128 bytes, got 0");
}

TEST_F(RequestDecoderTest, RefusesTooLongEpisodeId) {
  ExpectInvalid(
      [](v1::ActRequest* r) { r->set_episode_id(std::string(129, 'e')); },
      "episode_id: must be 1..128 bytes, got 129");
}

TEST_F(RequestDecoderTest, RefusesMalformedEpisodeState) {
  ExpectInvalid(
      [](v1::ActRequest* r) { r->mutable_state()->set_blob("garbage"); },
      "state.blob: too short: 7 bytes");
}

TEST_F(RequestDecoderTest, RefusesEpisodeStateIssuedForAnotherEpisodeId) {
  const std::string blob = decoder_.codec().Encode(History(1), "ep-2");
  ExpectRefused([&](v1::ActRequest* r) { r->mutable_state()->set_blob(blob); },
                absl::StatusCode::kInvalidArgument,
                "state.blob: checksum mismatch");
}

// The service parses a request's state once, where it enters; the decoder
// verifies and decodes that value and never reads the blob again (here the
// request's own blob is garbage: reading it would refuse the request).
TEST_F(RequestDecoderTest, DecodesTheParsedStateWithoutReadingTheBlobAgain) {
  const std::string blob = decoder_.codec().Encode(History(3, 0.125f), "ep-1");
  const ParsedEpisodeState state = EpisodeStateCodec::Parse(blob);
  v1::ActRequest request = GoodRequest();
  request.mutable_state()->set_blob("garbage");
  ScopedEpisodeStateReadCounts counts;
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(request, state);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 3);
  EXPECT_EQ(decoded->input.history.h_flow, std::vector<float>(32, 0.125f));
  EXPECT_EQ(counts.parses(), 0);
  EXPECT_EQ(counts.tag_checks(), 1);
}

// No byte the tag does not vouch for reaches the range checks or the model:
// an edit that puts a NaN into h_flow is refused by the tag, not by the
// value's check.
TEST_F(RequestDecoderTest, EditedStateIsRefusedByItsTagBeforeAnyValueIsRead) {
  std::string blob = decoder_.codec().Encode(History(3), "ep-1");
  // h_flow[0]: after magic, version, auth, key id, fingerprint length, the
  // fingerprint, the step and the count.
  const size_t h_flow0 = 4 + 2 + 2 + 4 + 2 + kFingerprint.size() + 8 + 4;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(&blob[h_flow0], &nan, 4);
  v1::ActRequest request = GoodRequest();
  request.mutable_state()->set_blob(blob);
  absl::StatusOr<DecodedRequest> decoded =
      decoder_.Decode(request, EpisodeStateCodec::Parse(blob));
  ASSERT_FALSE(decoded.ok());
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(decoded.status().message(),
              HasSubstr("state.blob: checksum mismatch"));
  EXPECT_THAT(decoded.status().message(), Not(HasSubstr("finite")));
}

// Parsed where the request enters, a malformed state is still reported in
// field order: a bad option before it wins.
TEST_F(RequestDecoderTest, ParsedStateErrorsComeInFieldOrder) {
  v1::ActRequest request = GoodRequest();
  request.mutable_state()->set_blob("garbage");
  request.mutable_options()->set_gcrf_mode(static_cast<v1::GcrfMode>(99));
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(
      request, EpisodeStateCodec::Parse(request.state().blob()));
  ASSERT_FALSE(decoded.ok());
  EXPECT_THAT(decoded.status().message(), HasSubstr("options.gcrf_mode"));
  request.mutable_options()->clear_gcrf_mode();
  decoded = decoder_.Decode(request,
                            EpisodeStateCodec::Parse(request.state().blob()));
  ASSERT_FALSE(decoded.ok());
  EXPECT_THAT(decoded.status().message(),
              HasSubstr("state.blob: too short: 7 bytes"));
}

TEST(SignedRequestDecoderTest, SignedStateOfTheRequestsEpisodeIsAccepted) {
  absl::StatusOr<EpisodeStateKeys> keys =
      EpisodeStateKeys::Parse(std::string(64, 'c'), "keys");
  ASSERT_TRUE(keys.ok()) << keys.status();
  const RequestDecoder decoder = *RequestDecoder::Create(
      TinyConfig(), kFingerprint, RequestLimits(), *keys);
  EXPECT_TRUE(decoder.codec().authenticated());
  v1::ActRequest request = GoodRequest();
  request.mutable_state()->set_blob(
      decoder.codec().Encode(History(2, 0.5f), "ep-1"));
  absl::StatusOr<DecodedRequest> decoded = decoder.Decode(request);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 2);
  request.set_episode_id("ep-2");
  EXPECT_THAT(decoder.Decode(request).status().message(),
              HasSubstr("state.blob: signature does not verify"));
}

TEST_F(RequestDecoderTest, RefusesForeignEpisodeStateAsFailedPrecondition) {
  const EpisodeStateCodec other(kOtherFingerprint, 32);
  ExpectRefused(
      [&](v1::ActRequest* r) {
        r->mutable_state()->set_blob(other.Encode(History(1), "ep-1"));
      },
      absl::StatusCode::kFailedPrecondition,
      "state.blob: episode state is from model " + kOtherFingerprint +
          ", this server runs " + kFingerprint + "; start a new episode");
}

TEST_F(RequestDecoderTest, RefusesUnknownGcrfMode) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_options()->set_gcrf_mode(static_cast<v1::GcrfMode>(9));
      },
      "options.gcrf_mode: unknown enum value 9");
}

TEST_F(RequestDecoderTest, RefusesUnknownPlacement) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_options()->set_placement(
            static_cast<v1::ResidualPlacement>(4));
      },
      "options.placement: unknown enum value 4");
}

TEST_F(RequestDecoderTest, RefusesUnknownReaderMode) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_options()->set_reader_mode(static_cast<v1::ReaderMode>(5));
      },
      "options.reader_mode: unknown enum value 5");
}

TEST_F(RequestDecoderTest, RtcOptionsAreMappedAndUnsetMeansOff) {
  absl::StatusOr<DecodedRequest> plain = decoder_.Decode(GoodRequest());
  ASSERT_TRUE(plain.ok()) << plain.status();
  EXPECT_EQ(plain->input.options.rtc.mode, RtcMode::kOff);
  v1::ActRequest request = GoodRequest();
  v1::RtcOptions* rtc = request.mutable_options()->mutable_rtc();
  rtc->set_mode(v1::RTC_MODE_GUIDED_HARD);
  rtc->set_executed_steps(5);
  rtc->set_delay_steps(3);
  rtc->set_max_guidance_weight(2.5f);
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(request);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->input.options.rtc.mode, RtcMode::kGuidedHard);
  EXPECT_EQ(decoded->input.options.rtc.executed_steps, 5);
  EXPECT_EQ(decoded->input.options.rtc.delay_steps, 3);
  EXPECT_EQ(decoded->input.options.rtc.max_guidance_weight, 2.5f);
}

// Each bad RTC input, with the field and the value in the message.
TEST_F(RequestDecoderTest, RefusesBadRtcOptionsNamingFieldAndValue) {
  const auto rtc = [](v1::RtcMode mode, uint32_t s, uint32_t d, float beta) {
    return [=](v1::ActRequest* r) {
      v1::RtcOptions* o = r->mutable_options()->mutable_rtc();
      o->set_mode(mode);
      o->set_executed_steps(s);
      o->set_delay_steps(d);
      o->set_max_guidance_weight(beta);
    };
  };
  ExpectInvalid(rtc(v1::RTC_MODE_GUIDED, 11, 0, 0.f),
                "options.rtc.executed_steps: 11 is outside [0, 10] (the "
                "action horizon H = 10)");
  ExpectInvalid(rtc(v1::RTC_MODE_GUIDED, 4294967295u, 0, 0.f),
                "options.rtc.executed_steps: 4294967295 is outside [0, 10]");
  ExpectInvalid(rtc(v1::RTC_MODE_GUIDED, 2, 3, 0.f),
                "options.rtc.delay_steps: 3 is more than executed_steps = 2 "
                "(the delay d must satisfy d <= s)");
  ExpectInvalid(rtc(v1::RTC_MODE_GUIDED, 7, 4, 0.f),
                "options.rtc.delay_steps: 4 is more than H - executed_steps = "
                "3 (H = 10; d <= H - s)");
  ExpectInvalid(rtc(v1::RTC_MODE_GUIDED, 4, 2, -0.5f),
                "options.rtc.max_guidance_weight: -0.5 must be finite and >= "
                "0 (0: the package default 10)");
  ExpectInvalid(rtc(v1::RTC_MODE_GUIDED, 4, 2, INFINITY),
                "options.rtc.max_guidance_weight: inf must be finite");
  ExpectInvalid(rtc(v1::RTC_MODE_GUIDED, 4, 2, std::nanf("")),
                "options.rtc.max_guidance_weight: nan must be finite");
  ExpectInvalid(rtc(static_cast<v1::RtcMode>(9), 0, 0, 0.f),
                "options.rtc.mode: unknown enum value 9");
}

TEST_F(RequestDecoderTest, PrefixModeNeedsAPackageTrainedForIt) {
  v1::ActRequest request = GoodRequest();
  v1::RtcOptions* rtc = request.mutable_options()->mutable_rtc();
  rtc->set_mode(v1::RTC_MODE_PREFIX);
  rtc->set_executed_steps(4);
  rtc->set_delay_steps(2);
  absl::StatusOr<DecodedRequest> decoded = decoder_.Decode(request);
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(decoded.status().message(),
              HasSubstr("options.rtc.mode: prefix (training-time RTC) needs a "
                        "package trained for it, and package \"tiny\" (" +
                        kFingerprint + ") is not"));
  ModelConfig trained = TinyConfig();
  trained.rtc = RtcConfig{10.f, /*prefix_trained=*/true,
                          /*prefix_max_delay_steps=*/2};
  const RequestDecoder decoder =
      *RequestDecoder::Create(trained, kFingerprint, RequestLimits());
  EXPECT_TRUE(decoder.Decode(request).ok());
  rtc->set_delay_steps(3);
  decoded = decoder.Decode(request);
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(decoded.status().message(),
              HasSubstr("options.rtc.delay_steps: 3 is more than the 2 package "
                        "\"tiny\" (" +
                        kFingerprint + ") was trained for"));
}

TEST_F(RequestDecoderTest, RefusesUnknownDiagnosticsLevel) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_options()->set_diagnostics(
            static_cast<v1::DiagnosticsLevel>(-1));
      },
      "options.diagnostics: unknown enum value -1");
}

TEST_F(RequestDecoderTest, RefusesUnknownPriority) {
  ExpectInvalid(
      [](v1::ActRequest* r) { r->set_priority(static_cast<v1::Priority>(3)); },
      "priority: unknown enum value 3");
}

TEST_F(RequestDecoderTest, RefusesStateFarOutsideTheNormalizationNamingIt) {
  // tiny normalizes with mean 0, std 1: 3e38 is 3e38 deviations away.
  ExpectInvalid(
      [](v1::ActRequest* r) { r->mutable_observation()->set_state(2, -3e38f); },
      "observation.state[2]: is -3e+38, 3e+38 standard deviations from the "
      "package's state_mean 0; at most 10000 are accepted");
}

TEST_F(RequestDecoderTest, AcceptsStateAtTheNormalizationBound) {
  v1::ActRequest request = GoodRequest();
  request.mutable_observation()->set_state(0, 1e4f);
  request.mutable_observation()->set_state(1, -1e4f);
  EXPECT_TRUE(decoder_.Decode(request).ok());
}

TEST_F(RequestDecoderTest, RefusesImagesOverThePixelBudgetFromTheirHeaders) {
  // Three 2048x2048 PNGs: each within the per-image 4096 limit, 12.6 Mpx
  // together against tiny's default budget of 3 x 1920 x 1200.
  const std::string png =
      Encode(std::vector<uint8_t>(2048 * 2048 * 3, 0), 2048, 2048, ".png");
  ExpectInvalid(
      [&](v1::ActRequest* r) {
        v1::Observation* obs = r->mutable_observation();
        obs->clear_images();
        for (v1::CameraSlot slot :
             {v1::CAMERA_SLOT_HEAD, v1::CAMERA_SLOT_WRIST_LEFT,
              v1::CAMERA_SLOT_WRIST_RIGHT}) {
          *obs->add_images() = EncodedImage(slot, v1::IMAGE_ENCODING_PNG, png);
        }
      },
      "observation.images: decoding them takes 12582912 pixels, more than "
      "the per-request budget of 6912000");
}

TEST(RequestDecoderCreateTest, DefaultPixelBudgetFollowsTheImageSize) {
  EXPECT_EQ(DefaultDecodedPixelBudget(32), 3 * 1920 * 1200);
  EXPECT_EQ(DefaultDecodedPixelBudget(512), 3 * 4096 * 4096);
  RequestLimits limits;
  limits.max_decoded_pixels_per_request = 100;
  const absl::StatusOr<RequestDecoder> decoder =
      RequestDecoder::Create(TinyConfig(), kFingerprint, limits);
  ASSERT_TRUE(decoder.ok());
  EXPECT_EQ(decoder->limits().max_decoded_pixels_per_request, 100);
  // GoodRequest's 64x32 PNG decodes to 2048 pixels, over a budget of 100.
  EXPECT_EQ(decoder->Decode(GoodRequest()).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(RequestDecoder::Create(TinyConfig(), kFingerprint, RequestLimits())
                ->limits()
                .max_decoded_pixels_per_request,
            3 * 1920 * 1200);
}

TEST(RequestDecoderCreateTest, RefusesBadStateBoundAndNegativeBudget) {
  RequestLimits limits;
  limits.max_abs_normalized_state = 0;
  EXPECT_EQ(RequestDecoder::Create(TinyConfig(), kFingerprint, limits)
                .status()
                .message(),
            "RequestLimits.max_abs_normalized_state=0 must be positive and "
            "finite");
  limits = RequestLimits();
  limits.max_decoded_pixels_per_request = -1;
  EXPECT_EQ(RequestDecoder::Create(TinyConfig(), kFingerprint, limits)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(RequestDecoderTest, ChecksStateBeforeDecodingImages) {
  ExpectInvalid(
      [](v1::ActRequest* r) {
        r->mutable_observation()->mutable_images(1)->set_data("junk");
        r->mutable_observation()->mutable_state()->RemoveLast();
      },
      "observation.state: has 7 values");
}

TEST(RequestDecoderCreateTest, RefusesNonPositiveLimitQuotingIt) {
  RequestLimits limits;
  limits.image.max_width = 0;
  absl::StatusOr<RequestDecoder> decoder =
      RequestDecoder::Create(TinyConfig(), kFingerprint, limits);
  ASSERT_FALSE(decoder.ok());
  EXPECT_EQ(decoder.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(decoder.status().message(),
            "RequestLimits.image.max_width=0 must be positive");
}

TEST(RequestDecoderCreateTest, HonoursCustomLimits) {
  RequestLimits limits;
  limits.max_episode_id_bytes = 4;
  absl::StatusOr<RequestDecoder> decoder =
      RequestDecoder::Create(TinyConfig(), kFingerprint, limits);
  ASSERT_TRUE(decoder.ok()) << decoder.status();
  v1::ActRequest request = GoodRequest();
  request.set_episode_id("ep-12");
  absl::StatusOr<DecodedRequest> decoded = decoder->Decode(request);
  ASSERT_FALSE(decoded.ok());
  EXPECT_EQ(decoded.status().message(),
            "episode_id: must be 1..4 bytes, got 5");
}

}  // namespace
}  // namespace gcvla

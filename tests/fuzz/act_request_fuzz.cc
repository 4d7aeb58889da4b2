// ActRequest wire bytes -> protobuf parse -> EpisodeStateCodec::Parse of its
// state -> RequestDecoder::Decode of both, as PolicyService::Submit runs them
// (every field's validation, the EpisodeState, the images). An accepted
// request is one the model can run: each present view exactly
// image_size^2 x 3 bytes, state_dim finite values, max_text_tokens tokens,
// h_flow empty or the model's width, the previous chunk empty or H_A x its
// physical dims, RTC options the model takes, a step in range. A refusal is
// INVALID_ARGUMENT (or FAILED_PRECONDITION, for a state from elsewhere)
// naming a field of the request.
#include <cmath>
#include <cstddef>
#include <cstdint>

#include "absl/strings/match.h"
#include "google/protobuf/stubs/logging.h"
#include "models/rtc.h"
#include "server/request_decoder.h"
#include "tests/fuzz/fuzz_util.h"

namespace {

bool NamesAField(absl::string_view message) {
  for (const char* field :
       {"episode_id", "observation", "state", "options", "priority"}) {
    if (absl::StartsWith(message, field)) return true;
  }
  return false;
}

}  // namespace

// Invalid UTF-8 in a string field is a parse failure, logged by protobuf
// once per input: keep the fuzzer's output readable.
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  google::protobuf::SetLogHandler(nullptr);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const gcvla::RequestDecoder* decoder = [] {
    gcvla::RequestLimits limits;
    limits.image.max_width = 1024;
    limits.image.max_height = 1024;
    limits.image.max_encoded_bytes = 1 << 20;
    return new gcvla::RequestDecoder(*gcvla::RequestDecoder::Create(
        gcvla::fuzz::TinyConfig(), "sha256:" + std::string(64, 'a'), limits));
  }();
  gcvla::v1::ActRequest request;
  if (!request.ParseFromArray(data, static_cast<int>(size))) return 0;

  // As PolicyService::Submit does: the state parsed once, where the request
  // enters, and the decoder handed that value.
  const absl::StatusOr<gcvla::DecodedRequest> decoded = decoder->Decode(
      request, gcvla::EpisodeStateCodec::Parse(request.state().blob()));
  if (!decoded.ok()) {
    const absl::Status& s = decoded.status();
    FUZZ_CHECK(s.code() == absl::StatusCode::kInvalidArgument ||
                   s.code() == absl::StatusCode::kFailedPrecondition,
               "unexpected code: %s", s.ToString().c_str());
    FUZZ_CHECK(NamesAField(s.message()), "names no field: %s",
               s.ToString().c_str());
    return 0;
  }
  const gcvla::ModelConfig& config = decoder->config();
  const gcvla::ActInput& input = decoded->input;
  const size_t view_bytes =
      static_cast<size_t>(config.image_size) * config.image_size * 3;
  bool any_view = false;
  for (int v = 0; v < gcvla::kNumViews; ++v) {
    any_view |= input.view_present[v];
    FUZZ_CHECK(
        input.images[v].size() == (input.view_present[v] ? view_bytes : 0),
        "view %d: %zu bytes", v, input.images[v].size());
  }
  FUZZ_CHECK(any_view, "accepted a request without images");
  FUZZ_CHECK(static_cast<int>(input.state.size()) == config.state_dim,
             "%zu state values", input.state.size());
  for (float q : input.state) FUZZ_CHECK(std::isfinite(q), "state %g", q);
  FUZZ_CHECK(
      static_cast<int>(input.text_tokens.size()) == config.max_text_tokens,
      "%zu tokens", input.text_tokens.size());
  FUZZ_CHECK(input.history.h_flow.empty() ||
                 static_cast<int>(input.history.h_flow.size()) ==
                     config.gcrf_context_part_dim,
             "h_flow has %zu values", input.history.h_flow.size());
  FUZZ_CHECK(input.history.previous_chunk.empty() ||
                 static_cast<int>(input.history.previous_chunk.size()) ==
                     gcvla::fuzz::PreviousChunkFloats(),
             "previous_chunk has %zu values",
             input.history.previous_chunk.size());
  const absl::Status rtc =
      gcvla::CheckRtcOptions(config, config.name, input.options.rtc);
  FUZZ_CHECK(rtc.ok(), "accepted RTC options the model refuses: %s",
             rtc.ToString().c_str());
  FUZZ_CHECK(decoded->step == input.history.step && decoded->step >= 0,
             "step %lld", static_cast<long long>(decoded->step));
  FUZZ_CHECK(!decoded->episode_id.empty(), "empty episode_id");
  return 0;
}

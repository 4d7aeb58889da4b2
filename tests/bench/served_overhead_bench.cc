// served_overhead_bench: where a served C = 1 request spends the time that
// is not model compute (issue #29, item 6). One closed-loop episode of unary
// Act calls with raw RGB8 views at the model's image size (as gcvla_loadgen
// --concurrency 1 --image_encoding rgb8), and after each, on the same
// channel, two calls the server answers at the door: the same request for a
// model it does not serve (NOT_FOUND before any decode: the gRPC call with
// the request's bytes, a tiny answer) and an empty request (INVALID_ARGUMENT:
// the call with neither). Client-side it times the call, and protobuf's
// serialize and parse of the request and of each response, which the
// server's and the client's gRPC threads do inside the call. Prints one JSON
// object. Single-threaded; not part of ctest.
#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <optional>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "nlohmann/json.hpp"

ABSL_FLAG(std::string, target, "127.0.0.1:50051", "the server");
ABSL_FLAG(int, requests, 1000, "measured Act calls (each with its two floors)");
ABSL_FLAG(int, warmup, 100, "Act calls before measuring");
ABSL_FLAG(int, episode_steps, 200, "steps before the episode restarts");
ABSL_FLAG(bool, floors, true,
          "also time the two door calls after each Act (false: Act alone, "
          "to see whether they disturb it)");
ABSL_FLAG(bool, bdp_probe, true,
          "the client channel's HTTP/2 BDP probe (GRPC_ARG_HTTP2_BDP_PROBE)");
ABSL_FLAG(std::string, json, "", "also write the result to this file");

namespace gcvla {
namespace {

using Clock = std::chrono::steady_clock;

double MicrosSince(Clock::time_point start) {
  return std::chrono::duration<double, std::micro>(Clock::now() - start)
      .count();
}

// Mean of each measured quantity, microseconds unless named otherwise.
struct Sums {
  double latency = 0, queue = 0, preprocess = 0, compute = 0, total = 0;
  double floor_payload = 0, floor_empty = 0;
  double request_serialize = 0, request_parse = 0;
  double response_serialize = 0, response_parse = 0;
  double batch_size = 0, request_bytes = 0, response_bytes = 0;
  int n = 0;
  // Per request, for medians: a mean takes in every preemption of this
  // shared machine's cores.
  std::vector<double> overhead, queue_each, outside_each;
  std::vector<double> floor_payload_each, floor_empty_each;
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

v1::ActRequest Observation(const v1::ModelInfo& info, std::mt19937* rng) {
  v1::ActRequest request;
  request.set_episode_id("served-overhead");
  v1::Observation* obs = request.mutable_observation();
  obs->set_instruction("reach the red cube");
  const int side = static_cast<int>(info.image_size());
  std::string pixels(static_cast<size_t>(side) * side * 3, '\0');
  for (const int slot : info.camera_slots()) {
    for (char& c : pixels) c = static_cast<char>((*rng)() & 0xff);
    v1::CameraImage* image = obs->add_images();
    image->set_slot(static_cast<v1::CameraSlot>(slot));
    image->set_encoding(v1::IMAGE_ENCODING_RGB8);
    image->set_width(side);
    image->set_height(side);
    image->set_data(pixels);
  }
  for (uint32_t i = 0; i < info.state_dim(); ++i) obs->add_state(0.01f * i);
  request.mutable_options()->set_diagnostics(v1::DIAGNOSTICS_LEVEL_SUMMARY);
  return request;
}

// Serialize and parse times of `message`, best of 5 (cache-warm, as gRPC's).
template <typename M>
void CodecMicros(const M& message, double* serialize, double* parse) {
  double best_s = 1e18, best_p = 1e18;
  for (int i = 0; i < 5; ++i) {
    std::string bytes;
    const Clock::time_point s = Clock::now();
    message.SerializeToString(&bytes);
    best_s = std::min(best_s, MicrosSince(s));
    M back;
    const Clock::time_point p = Clock::now();
    back.ParseFromString(bytes);
    best_p = std::min(best_p, MicrosSince(p));
  }
  *serialize += best_s;
  *parse += best_p;
}

// One call of `rpc` on a fresh context; its client-side latency.
template <typename Rpc>
double TimedCall(Rpc rpc, grpc::Status* status) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() +
                       std::chrono::seconds(60));
  const Clock::time_point start = Clock::now();
  *status = rpc(&context);
  return MicrosSince(start);
}

// The two door calls after an Act with `request`: {same request for a model
// the server does not serve, empty request}, client-side microseconds.
std::pair<double, double> Floors(v1::PolicyService::Stub& stub,
                                 const v1::ActRequest& request) {
  v1::ActRequest unknown = request;
  unknown.mutable_model()->set_name("served-overhead-no-such-model");
  v1::ActResponse ignored;
  grpc::Status refused;
  const double payload = TimedCall(
      [&](grpc::ClientContext* c) { return stub.Act(c, unknown, &ignored); },
      &refused);
  const double empty = TimedCall(
      [&](grpc::ClientContext* c) {
        return stub.Act(c, v1::ActRequest(), &ignored);
      },
      &refused);
  return {payload, empty};
}

void Record(const v1::ActRequest& request, const v1::ActResponse& response,
            double latency, std::optional<std::pair<double, double>> floors,
            Sums* sums) {
  const v1::ServerTiming& t = response.timing();
  sums->latency += latency;
  sums->queue += t.queue_us();
  sums->preprocess += t.preprocess_us();
  sums->compute += t.compute_us();
  sums->total += t.total_us();
  sums->batch_size += t.batch_size();
  sums->overhead.push_back(latency - t.compute_us());
  sums->queue_each.push_back(t.queue_us());
  sums->outside_each.push_back(latency - t.total_us());
  if (floors.has_value()) {
    sums->floor_payload += floors->first;
    sums->floor_empty += floors->second;
    sums->floor_payload_each.push_back(floors->first);
    sums->floor_empty_each.push_back(floors->second);
  }
  sums->request_bytes += request.ByteSizeLong();
  sums->response_bytes += response.ByteSizeLong();
  CodecMicros(request, &sums->request_serialize, &sums->request_parse);
  CodecMicros(response, &sums->response_serialize, &sums->response_parse);
  ++sums->n;
}

// One step of the episode; false (and a message) when the server failed it.
bool Step(v1::PolicyService::Stub& stub, v1::ActRequest* request, bool measure,
          Sums* sums) {
  v1::ActResponse response;
  grpc::Status status;
  const double latency = TimedCall(
      [&](grpc::ClientContext* c) { return stub.Act(c, *request, &response); },
      &status);
  if (!status.ok()) {
    std::fprintf(stderr, "Act: %s\n", status.error_message().c_str());
    return false;
  }
  std::optional<std::pair<double, double>> floors;
  if (absl::GetFlag(FLAGS_floors)) floors = Floors(stub, *request);
  if (measure) Record(*request, response, latency, floors, sums);
  *request->mutable_state() = response.next_state();
  return true;
}

nlohmann::json Result(const Sums& s) {
  const double n = std::max(s.n, 1);
  const double latency = s.latency / n, total = s.total / n;
  const double queue = s.queue / n, preprocess = s.preprocess / n;
  const double compute = s.compute / n;
  return {
      {"requests", s.n},
      {"mean_latency_us", latency},
      {"mean_compute_us", compute},
      {"latency_minus_compute_us", latency - compute},
      {"median_latency_minus_compute_us", Median(s.overhead)},
      {"median_queue_us", Median(s.queue_each)},
      {"median_outside_server_total_us", Median(s.outside_each)},
      {"server",
       {{"mean_queue_us", queue},
        {"mean_preprocess_us", preprocess},
        {"mean_total_us", total},
        {"mean_batch_size", s.batch_size / n},
        {"rest_of_total_us", total - queue - preprocess - compute}}},
      {"outside_server_total_us", latency - total},
      {"floor_same_request_not_found_us", s.floor_payload / n},
      {"floor_empty_request_us", s.floor_empty / n},
      {"median_floor_same_request_not_found_us", Median(s.floor_payload_each)},
      {"median_floor_empty_request_us", Median(s.floor_empty_each)},
      {"protobuf_us",
       {{"request_serialize", s.request_serialize / n},
        {"request_parse", s.request_parse / n},
        {"response_serialize", s.response_serialize / n},
        {"response_parse", s.response_parse / n}}},
      {"mean_request_bytes", s.request_bytes / n},
      {"mean_response_bytes", s.response_bytes / n}};
}

int Run() {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_HTTP2_BDP_PROBE, absl::GetFlag(FLAGS_bdp_probe) ? 1 : 0);
  auto channel = grpc::CreateCustomChannel(
      absl::GetFlag(FLAGS_target), grpc::InsecureChannelCredentials(), args);
  auto stub = v1::PolicyService::NewStub(channel);
  v1::ModelInfo info;
  grpc::Status status = [&] {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(120));
    context.set_wait_for_ready(true);
    return stub->GetModelInfo(&context, v1::GetModelInfoRequest(), &info);
  }();
  if (!status.ok()) {
    std::fprintf(stderr, "GetModelInfo: %s\n", status.error_message().c_str());
    return 1;
  }
  std::mt19937 rng(7);
  const v1::ActRequest fresh = Observation(info, &rng);
  v1::ActRequest request = fresh;
  Sums sums;
  const int warmup = absl::GetFlag(FLAGS_warmup);
  const int steps = absl::GetFlag(FLAGS_episode_steps);
  for (int i = 0; i < warmup + absl::GetFlag(FLAGS_requests); ++i) {
    if (i % steps == 0) request = fresh;  // a new episode
    if (!Step(*stub, &request, i >= warmup, &sums)) return 1;
  }
  nlohmann::json result = Result(sums);
  result["target"] = absl::GetFlag(FLAGS_target);
  result["config_name"] = info.config_name();
  result["image_size"] = info.image_size();
  result["floors"] = absl::GetFlag(FLAGS_floors);
  result["client_bdp_probe"] = absl::GetFlag(FLAGS_bdp_probe);
  const std::string text = result.dump(1);
  std::printf("%s\n", text.c_str());
  if (const std::string path = absl::GetFlag(FLAGS_json); !path.empty()) {
    std::ofstream(path) << text << "\n";
  }
  return 0;
}

}  // namespace
}  // namespace gcvla

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return gcvla::Run();
}

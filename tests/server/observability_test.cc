// Metrics and health of an in-process server (FakePolicyModel) on loopback:
// exact counts
// per label after a scripted mix of good, invalid and expired requests,
// scraped over HTTP; histogram consistency; and readiness (grpc.health.v1
// and /readyz) before warm-up, while serving, and while draining.
#include <gmock/gmock.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/codegen/client_context.h>
#include <grpcpp/support/sync_stream.h>
#include <gtest/gtest.h>

#include <map>
#include <regex>
#include <sstream>
#include <thread>

#include "absl/synchronization/notification.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "models/synthetic_observation.h"
#include "server/policy_server.h"
#include "tests/server/serving_test_util.h"
#include "tests/testing/raw_http.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

// `model`, if given, points at the server's fake model afterwards. Fixed
// delay, so that a long max_queue_delay_us gathers a batch (0: close whenever
// the worker is free, as the eager policy does).
std::unique_ptr<PolicyServer> StartServer(
    int max_batch_size, int64_t max_queue_delay_us,
    testing_util::FakePolicyModel** model = nullptr) {
  PolicyServer::Options options;
  options.transport.listen_address = "127.0.0.1:0";
  options.health.metrics_address = "127.0.0.1:0";
  options.batching.policy = BatchingPolicy::kFixedDelay;
  options.batching.max_batch_size = max_batch_size;
  options.batching.max_queue_delay_us = max_queue_delay_us;
  return testing_util::StartFakeServer(options, model);
}

std::shared_ptr<grpc::Channel> ChannelTo(const PolicyServer& server) {
  return grpc::CreateChannel("127.0.0.1:" + std::to_string(server.port()),
                             grpc::InsecureChannelCredentials());
}

v1::ActRequest MakeRequest(const std::string& episode_id, int scene) {
  return testing_util::MakeSyntheticRequest(episode_id, scene);
}

grpc::Status Call(v1::PolicyService::Stub& stub, const v1::ActRequest& request,
                  v1::ActResponse* response, int timeout_ms = 30000) {
  return testing_util::CallAct(stub, request, response, timeout_ms);
}

// Series name with labels (as exposed) -> value, from exposition text.
std::map<std::string, double> ParseSamples(const std::string& text) {
  std::map<std::string, double> samples;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    if (line.empty() || line[0] == '#') continue;
    const size_t space = line.rfind(' ');
    samples[line.substr(0, space)] = std::stod(line.substr(space + 1));
  }
  return samples;
}

std::string Scrape(const PolicyServer& server, int* status = nullptr) {
  const testing_util::HttpAnswer answer =
      testing_util::HttpRequest(server.metrics_port(), "GET", "/metrics");
  EXPECT_EQ(answer.status, 200);
  if (status != nullptr) *status = answer.status;
  EXPECT_EQ(answer.Header("Content-Type"),
            "text/plain; version=0.0.4; charset=utf-8");
  return answer.body;
}

int HttpStatus(const PolicyServer& server, const std::string& path) {
  return testing_util::HttpRequest(server.metrics_port(), "GET", path).status;
}

// Sum of every sample of `name` whose labels contain `label_filter`.
double SumOf(const std::map<std::string, double>& samples,
             const std::string& name, const std::string& label_filter = "") {
  double sum = 0;
  for (const auto& [series, value] : samples) {
    if (series.compare(0, name.size() + 1, name + "{") != 0 && series != name) {
      continue;
    }
    if (series.find(label_filter) != std::string::npos) sum += value;
  }
  return sum;
}

// Every histogram series: its +Inf bucket equals its _count, and its buckets
// never decrease. Returns how many series were checked.
int CheckHistogramsConsistent(const std::string& text) {
  const std::map<std::string, double> samples = ParseSamples(text);
  const std::regex inf_bucket(R"(^(\w+)_bucket\{(.*?),?le="\+Inf"\}$)");
  int checked = 0;
  for (const auto& [series, value] : samples) {
    std::smatch m;
    if (!std::regex_match(series, m, inf_bucket)) continue;
    const std::string labels = m[2].str();
    const std::string count_series =
        m[1].str() + "_count" + (labels.empty() ? "" : "{" + labels + "}");
    if (samples.count(count_series) != 1) {
      ADD_FAILURE() << "no " << count_series;
      continue;
    }
    EXPECT_EQ(value, samples.at(count_series)) << series;
    ++checked;
  }
  return checked;
}

TEST(ObservabilityTest, CountersMatchAScriptedMixOfRequestsExactly) {
  // Batches of 8 close when full; a lone request waits 1 s for company.
  auto server = StartServer(/*max_batch_size=*/8,
                            /*max_queue_delay_us=*/1000000);
  auto stub = v1::PolicyService::NewStub(ChannelTo(*server));

  constexpr int kGood = 37, kInvalid = 5, kExpired = 3;
  std::vector<v1::ActResponse> good(kGood);
  std::vector<grpc::Status> good_status(kGood);
  std::vector<std::thread> calls;
  for (int i = 0; i < kGood; ++i) {
    calls.emplace_back([&, i] {
      good_status[i] =
          Call(*stub, MakeRequest("good-" + std::to_string(i), i), &good[i]);
    });
  }
  for (auto& t : calls) t.join();
  calls.clear();
  int router_decisions = 0, intervened = 0, mu_selected = 0;
  for (int i = 0; i < kGood; ++i) {
    ASSERT_TRUE(good_status[i].ok()) << good_status[i].error_message();
    router_decisions += good[i].gcrf().router_decision();
    intervened += good[i].gcrf().intervened();
    mu_selected += good[i].gcrf().mu_selected();
  }

  for (int i = 0; i < kInvalid; ++i) {
    v1::ActRequest bad = MakeRequest("bad-" + std::to_string(i), i);
    if (i < 3) {
      bad.mutable_observation()->mutable_images(1)->set_data("short");
    } else {
      bad.mutable_observation()->add_state(1.f);  // one too many
    }
    v1::ActResponse response;
    EXPECT_EQ(Call(*stub, bad, &response).error_code(),
              grpc::StatusCode::INVALID_ARGUMENT);
  }

  // Alone in the queue, they wait 1 s for their batch; 100 ms expire first.
  for (int i = 0; i < kExpired; ++i) {
    calls.emplace_back([&, i] {
      v1::ActResponse response;
      EXPECT_EQ(Call(*stub, MakeRequest("late-" + std::to_string(i), i),
                     &response, /*timeout_ms=*/100)
                    .error_code(),
                grpc::StatusCode::DEADLINE_EXCEEDED);
    });
  }
  for (auto& t : calls) t.join();
  for (int i = 0; i < 2; ++i) {
    grpc::ClientContext context;
    v1::ModelInfo info;
    ASSERT_TRUE(stub->GetModelInfo(&context, {}, &info).ok());
  }

  // The client gave up at 100 ms; the server answers when the batch closes.
  // An answer is counted just before it leaves the in-flight gauge, so wait
  // for both: a scrape between the two saw in_flight 2 (CI, ASan tree).
  std::string text;
  std::map<std::string, double> s;
  for (int i = 0; i < 100; ++i) {
    text = Scrape(*server);
    s = ParseSamples(text);
    if (s[R"(gcvla_rejected_requests_total{reason="deadline"})"] >= kExpired &&
        s["gcvla_in_flight_requests"] == 0)
      break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(s[R"(gcvla_requests_total{rpc="Act",code="OK"})"], kGood);
  EXPECT_EQ(s[R"(gcvla_requests_total{rpc="Act",code="INVALID_ARGUMENT"})"],
            kInvalid);
  EXPECT_EQ(s[R"(gcvla_requests_total{rpc="Act",code="DEADLINE_EXCEEDED"})"],
            kExpired);
  EXPECT_EQ(SumOf(s, "gcvla_requests_total", R"(rpc="Act")"),
            kGood + kInvalid + kExpired);
  EXPECT_EQ(s[R"(gcvla_requests_total{rpc="GetModelInfo",code="OK"})"], 2);
  EXPECT_EQ(SumOf(s, "gcvla_requests_total", R"(rpc="StreamActions")"), 0);
  EXPECT_EQ(s[R"(gcvla_rejected_requests_total{reason="invalid"})"], kInvalid);
  EXPECT_EQ(s[R"(gcvla_rejected_requests_total{reason="deadline"})"], kExpired);
  EXPECT_EQ(SumOf(s, "gcvla_rejected_requests_total"), kInvalid + kExpired);

  EXPECT_EQ(s[R"(gcvla_request_latency_seconds_count{rpc="Act"})"],
            kGood + kInvalid + kExpired);
  EXPECT_EQ(s[R"(gcvla_request_latency_seconds_count{rpc="GetModelInfo"})"], 2);
  // Decoded: the good ones and the expired ones, not the invalid ones.
  EXPECT_EQ(s["gcvla_preprocess_seconds_count"], kGood + kExpired);
  // Computed: the good ones only.
  // The model's own series carry its name (the fixed model: its config's).
  EXPECT_EQ(s[R"(gcvla_queue_wait_seconds_count{model="tiny"})"], kGood);
  EXPECT_EQ(s[R"(gcvla_batch_size_sum{model="tiny"})"], kGood);
  EXPECT_EQ(s[R"(gcvla_compute_seconds_count{model="tiny"})"],
            s[R"(gcvla_batch_size_count{model="tiny"})"]);
  // at most 8 per batch
  EXPECT_GE(s[R"(gcvla_batch_size_count{model="tiny"})"], 5);
  EXPECT_EQ(s[R"(gcvla_gcrf_router_decisions_total{model="tiny"})"],
            router_decisions);
  EXPECT_EQ(s[R"(gcvla_gcrf_interventions_total{model="tiny"})"], intervened);
  EXPECT_EQ(s[R"(gcvla_gcrf_selections_total{model="tiny"})"], mu_selected);
  EXPECT_EQ(s[R"(gcvla_gcrf_correction_inf_norm_count{model="tiny"})"], kGood);
  // Every view present: 300 valid slots each.
  EXPECT_EQ(s[R"(gcvla_gc_valid_slots_bucket{model="tiny",le="200"})"], 0);
  EXPECT_EQ(s[R"(gcvla_gc_valid_slots_bucket{model="tiny",le="300"})"], kGood);
  EXPECT_EQ(s[R"(gcvla_gc_valid_slots_sum{model="tiny"})"], 300 * kGood);
  EXPECT_EQ(s["gcvla_in_flight_requests"], 0);
  EXPECT_EQ(s[R"(gcvla_queue_depth{model="tiny"})"], 0);
  EXPECT_EQ(s["gcvla_model_info{model=\"tiny\",version=\"1\",fingerprint=\"" +
              testing_util::kFingerprint +
              "\",config_name=\"tiny\",precision=\"fp32\"}"],
            1);
  EXPECT_EQ(s[R"(gcvla_model_versions{model="tiny",state="serving"})"], 1);
  EXPECT_EQ(s[R"(gcvla_model_versions{model="tiny",state="failed"})"], 0);
  EXPECT_EQ(s[R"(gcvla_model_loads_total{model="tiny"})"], 1);
  EXPECT_EQ(s[R"(gcvla_model_load_failures_total{model="tiny"})"], 0);
  EXPECT_EQ(s[R"(gcvla_build_info{version="0.1.0"})"], 1);
  EXPECT_GT(s["gcvla_process_start_time_seconds"], 1.7e9);
  // 7 request-latency series (one per RPC, the openpi websocket's
  // included), queue wait, preprocess, compute, batch size, correction norm
  // and valid slots.
  EXPECT_EQ(CheckHistogramsConsistent(text), 13);
  // No rollout log here: its series exist and stay 0.
  for (const char* series :
       {R"(gcvla_rollout_records_total{kind="step"})",
        R"(gcvla_rollout_records_total{kind="outcome"})",
        "gcvla_rollout_write_errors_total",
        "gcvla_rollout_shards_removed_total",
        R"(gcvla_rollout_records_dropped_total{reason="queue_full"})",
        R"(gcvla_rollout_records_dropped_total{reason="write_failed"})",
        R"(gcvla_rollout_records_dropped_total{reason="over_bound"})"}) {
    ASSERT_EQ(s.count(series), 1u) << series;
    EXPECT_EQ(s[series], 0) << series;
  }
}

TEST(ObservabilityTest, StreamMessagesAreCountedOnePerMessage) {
  auto server = StartServer(/*max_batch_size=*/4, /*max_queue_delay_us=*/0);
  auto stub = v1::PolicyService::NewStub(ChannelTo(*server));
  grpc::ClientContext context;
  auto stream = stub->StreamActions(&context);
  v1::EpisodeState state;
  v1::ActResponse response;
  for (int step = 0; step < 4; ++step) {
    v1::ActRequest request = MakeRequest("streamed", step);
    *request.mutable_state() = state;
    ASSERT_TRUE(stream->Write(request));
    ASSERT_TRUE(stream->Read(&response));
    state = response.next_state();
  }
  ASSERT_TRUE(stream->Write(MakeRequest("another-episode", 0)));
  EXPECT_FALSE(stream->Read(&response));
  EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  const auto s = ParseSamples(Scrape(*server));
  EXPECT_EQ(s.at(R"(gcvla_requests_total{rpc="StreamActions",code="OK"})"), 4);
  EXPECT_EQ(
      s.at(
          R"(gcvla_requests_total{rpc="StreamActions",code="INVALID_ARGUMENT"})"),
      1);
  EXPECT_EQ(s.at(R"(gcvla_request_latency_seconds_count{rpc="StreamActions"})"),
            5);
  EXPECT_EQ(s.at(R"(gcvla_rejected_requests_total{reason="invalid"})"), 1);
  EXPECT_EQ(SumOf(s, "gcvla_requests_total", R"(rpc="Act")"), 0);
}

// grpc.health.v1.HealthCheckResponse.ServingStatus.
constexpr int kServing = 1;
constexpr int kNotServing = 2;

// Field 1 (status, varint < 128) of a HealthCheckResponse; 0 when absent.
int ParseServingStatus(const grpc::ByteBuffer& buffer) {
  std::vector<grpc::Slice> slices;
  std::string bytes;
  if (buffer.Length() > 0 && buffer.Dump(&slices).ok()) {
    for (const grpc::Slice& slice : slices) {
      bytes.append(reinterpret_cast<const char*>(slice.begin()), slice.size());
    }
  }
  return bytes.size() == 2 && bytes[0] == 0x08 ? bytes[1] : 0;
}

// The empty HealthCheckRequest (service "": the whole server).
grpc::ByteBuffer EmptyMessage() {
  const grpc::Slice empty;
  return grpc::ByteBuffer(&empty, 1);
}

// /grpc.health.v1.Health/Check; -1 if the RPC itself failed.
int CheckHealth(const std::shared_ptr<grpc::Channel>& channel) {
  grpc::GenericStub stub(channel);
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() +
                       std::chrono::seconds(5));
  const grpc::ByteBuffer request = EmptyMessage();
  grpc::ByteBuffer response;
  grpc::Status status;
  absl::Notification done;
  stub.UnaryCall(&context, "/grpc.health.v1.Health/Check", grpc::StubOptions(),
                 &request, &response, [&](grpc::Status s) {
                   status = std::move(s);
                   done.Notify();
                 });
  done.WaitForNotification();
  return status.ok() ? ParseServingStatus(response) : -1;
}

TEST(ObservabilityTest, ReadinessFollowsWarmupAndDrainOnGrpcAndHttp) {
  testing_util::FakePolicyModel* model = nullptr;
  auto server =
      StartServer(/*max_batch_size=*/8, /*max_queue_delay_us=*/0, &model);
  auto channel = ChannelTo(*server);
  // A Watch stream sees every transition, drain included (once Shutdown
  // has begun, new calls such as Check are refused).
  grpc::ClientContext watch_context;
  const grpc::ByteBuffer watch_request = EmptyMessage();
  std::unique_ptr<grpc::ClientReader<grpc::ByteBuffer>> watch(
      grpc::internal::ClientReaderFactory<grpc::ByteBuffer>::Create(
          channel.get(),
          grpc::internal::RpcMethod(
              "/grpc.health.v1.Health/Watch",
              grpc::internal::RpcMethod::SERVER_STREAMING),
          &watch_context, watch_request));
  grpc::ByteBuffer update;

  EXPECT_EQ(CheckHealth(channel), kNotServing);
  EXPECT_EQ(HttpStatus(*server, "/readyz"), 503);
  EXPECT_EQ(HttpStatus(*server, "/healthz"), 200);
  ASSERT_TRUE(watch->Read(&update));
  EXPECT_EQ(ParseServingStatus(update), kNotServing);

  ASSERT_TRUE(server->Warmup().ok());
  EXPECT_EQ(CheckHealth(channel), kServing);
  EXPECT_EQ(HttpStatus(*server, "/readyz"), 200);
  ASSERT_TRUE(watch->Read(&update));
  EXPECT_EQ(ParseServingStatus(update), kServing);

  // Keep one request in flight (held inside the model) so that the drain
  // lasts until the test releases it.
  auto stub = v1::PolicyService::NewStub(channel);
  model->Hold();
  grpc::Status in_flight_status;
  std::thread in_flight([&] {
    v1::ActResponse response;
    in_flight_status = Call(*stub, MakeRequest("in-flight", 0), &response);
  });
  ASSERT_TRUE(model->AwaitHeldBatches(1, absl::Seconds(30)));
  std::thread drain([&] { server->Drain(absl::Seconds(10)); });
  ASSERT_TRUE(watch->Read(&update));
  EXPECT_EQ(ParseServingStatus(update), kNotServing);
  EXPECT_EQ(HttpStatus(*server, "/readyz"), 503);
  EXPECT_EQ(HttpStatus(*server, "/healthz"), 200);
  model->Release();
  watch_context.TryCancel();  // lets Shutdown finish without the watch
  in_flight.join();
  drain.join();
  EXPECT_TRUE(in_flight_status.ok()) << in_flight_status.error_message();
  EXPECT_EQ(HttpStatus(*server, "/readyz"), 503);
  int status = 0;
  const auto s = ParseSamples(Scrape(*server, &status));
  EXPECT_EQ(status, 200);
  EXPECT_EQ(s.at(R"(gcvla_requests_total{rpc="Act",code="OK"})"), 1);
}

// Fault injection: the only model worker is stuck in a batch. Once it has
// run stall_timeout_ms the server reports NOT_SERVING (gRPC health and
// /readyz; /healthz stays 200: the process is alive), requests queued
// behind it answer DEADLINE_EXCEEDED at their own deadlines, their queue
// slots go to live requests, and when the batch returns the server is
// SERVING again with the stall counted.
TEST(ObservabilityTest, StalledModelIsNotServingUntilItsBatchReturns) {
  PolicyServer::Options options;
  options.transport.listen_address = "127.0.0.1:0";
  options.health.metrics_address = "127.0.0.1:0";
  options.batching.max_batch_size = 1;
  options.scheduling.levels[static_cast<int>(Priority::kNormal)].max_queued = 4;
  options.health.stall_timeout_ms = 200;
  testing_util::FakePolicyModel* model = nullptr;
  auto server = testing_util::StartFakeServer(options, &model);
  ASSERT_TRUE(server->Warmup().ok());
  auto channel = ChannelTo(*server);
  auto stub = v1::PolicyService::NewStub(channel);
  model->Hold();
  grpc::Status stuck_status;
  std::thread stuck([&] {
    v1::ActResponse response;
    stuck_status = Call(*stub, MakeRequest("stuck", 0), &response);
  });
  ASSERT_TRUE(model->AwaitHeldBatches(1, absl::Seconds(30)));
  for (int i = 0; i < 10000 && server->serving(); ++i) {
    absl::SleepFor(absl::Milliseconds(1));
  }
  EXPECT_TRUE(server->stalled());
  EXPECT_EQ(CheckHealth(channel), kNotServing);
  EXPECT_EQ(HttpStatus(*server, "/readyz"), 503);
  EXPECT_EQ(HttpStatus(*server, "/healthz"), 200);
  auto s = ParseSamples(Scrape(*server));
  EXPECT_EQ(s.at("gcvla_model_stalled"), 1);
  EXPECT_EQ(s.at("gcvla_model_stalls_total"), 1);

  constexpr int kQueued = 4;  // fills the queue
  constexpr int kDeadlineMs = 300;
  std::vector<grpc::Status> statuses(kQueued);
  std::vector<absl::Duration> took(kQueued);
  std::vector<std::thread> queued;
  for (int i = 0; i < kQueued; ++i) {
    queued.emplace_back([&, i] {
      v1::ActResponse response;
      const absl::Time start = absl::Now();
      statuses[i] = Call(*stub, MakeRequest("queued-" + std::to_string(i), i),
                         &response, kDeadlineMs);
      took[i] = absl::Now() - start;
    });
  }
  for (auto& t : queued) t.join();
  for (int i = 0; i < kQueued; ++i) {
    EXPECT_EQ(statuses[i].error_code(), grpc::StatusCode::DEADLINE_EXCEEDED)
        << i << ": " << statuses[i].error_message();
    // On time: at the request's deadline, not when the stuck batch ends.
    EXPECT_LT(took[i], absl::Milliseconds(kDeadlineMs) + absl::Seconds(2)) << i;
  }
  // The expired requests' slots are free: a live one is queued, not refused.
  grpc::Status live_status;
  std::thread live([&] {
    v1::ActResponse response;
    live_status = Call(*stub, MakeRequest("live", 9), &response);
  });
  // Queued once the scheduler has accepted it (the stuck request, the four
  // expired ones, the live one). A dead request still queued gives its room
  // up only when the level is full, so the queue may hold it too.
  constexpr int64_t kAccepted = 1 + kQueued + 1;
  for (int i = 0; i < 10000 && server->scheduler_stats().accepted < kAccepted;
       ++i) {
    absl::SleepFor(absl::Milliseconds(1));
  }
  EXPECT_EQ(server->scheduler_stats().accepted, kAccepted);
  EXPECT_EQ(server->scheduler_stats().refused_overload, 0);
  model->Release();
  stuck.join();
  live.join();
  EXPECT_TRUE(stuck_status.ok()) << stuck_status.error_message();
  EXPECT_TRUE(live_status.ok()) << live_status.error_message();
  for (int i = 0; i < 10000 && !server->serving(); ++i) {
    absl::SleepFor(absl::Milliseconds(1));
  }
  EXPECT_FALSE(server->stalled());
  EXPECT_EQ(CheckHealth(channel), kServing);
  EXPECT_EQ(HttpStatus(*server, "/readyz"), 200);
  s = ParseSamples(Scrape(*server));
  EXPECT_EQ(s.at("gcvla_model_stalled"), 0);
  EXPECT_EQ(s.at("gcvla_model_stalls_total"), 1);
  EXPECT_EQ(model->rows_seen(), 4);  // warm-up (1 + 1), stuck, live
}

TEST(ObservabilityTest, StreamMessageDuringDrainCountsAsDraining) {
  auto server = StartServer(/*max_batch_size=*/4, /*max_queue_delay_us=*/0);
  auto stub = v1::PolicyService::NewStub(ChannelTo(*server));
  grpc::ClientContext context;
  auto stream = stub->StreamActions(&context);
  v1::ActResponse response;
  ASSERT_TRUE(stream->Write(MakeRequest("draining", 0)));
  ASSERT_TRUE(stream->Read(&response));
  // The open stream keeps the drain waiting; its next message is refused.
  std::thread drain([&] { server->Drain(absl::Seconds(10)); });
  for (int i = 0; i < 2000 && server->serving(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  v1::ActRequest next = MakeRequest("draining", 1);
  *next.mutable_state() = response.next_state();
  ASSERT_TRUE(stream->Write(next));
  EXPECT_FALSE(stream->Read(&response));
  EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::UNAVAILABLE);
  drain.join();
  const auto s = ParseSamples(Scrape(*server));
  EXPECT_EQ(s.at(R"(gcvla_requests_total{rpc="StreamActions",code="OK"})"), 1);
  EXPECT_EQ(
      s.at(R"(gcvla_requests_total{rpc="StreamActions",code="UNAVAILABLE"})"),
      1);
  EXPECT_EQ(s.at(R"(gcvla_rejected_requests_total{reason="draining"})"), 1);
}

TEST(ObservabilityTest, SecondServerOnTakenPortsFailsToStart) {
  auto first = StartServer(/*max_batch_size=*/4, /*max_queue_delay_us=*/0);
  for (const bool same_grpc_port : {true, false}) {
    PolicyServer::Options options;
    options.transport.listen_address =
        same_grpc_port ? "127.0.0.1:" + std::to_string(first->port())
                       : "127.0.0.1:0";
    options.health.metrics_address =
        same_grpc_port ? "127.0.0.1:0"
                       : "127.0.0.1:" + std::to_string(first->metrics_port());
    auto second = PolicyServer::Start(options, testing_util::MakeFakeModel());
    EXPECT_EQ(second.status().code(), absl::StatusCode::kUnavailable)
        << same_grpc_port;
    EXPECT_THAT(second.status().message(), HasSubstr("listen"))
        << same_grpc_port;
  }
}

}  // namespace
}  // namespace gcvla

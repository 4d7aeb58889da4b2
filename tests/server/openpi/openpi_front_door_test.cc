// The openpi front door in process: a PolicyServer on a FakePolicyModel with
// --openpi_listen, driven by a Boost.Beast websocket client. Metadata, an
// episode whose actions equal gRPC's for the same episode id to the float,
// an error frame then a good answer, reset, auth (401/403), 16 connections
// batching together, the message bound (1009), healthz, and drain (1001).
// The sanitizer trees run it (tests/sanitize/run.sh).
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <cstdio>
#include <fstream>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "server/openpi/ndarray.h"
#include "server/openpi/observation_decoder.h"
#include "server/policy_server.h"
#include "tests/server/openpi/msgpack_builder.h"
#include "tests/server/openpi/ws_test_client.h"
#include "tests/server/serving_test_util.h"

namespace gcvla::openpi {
namespace {

namespace beast = boost::beast;
namespace http = boost::beast::http;
namespace websocket = boost::beast::websocket;
namespace net = boost::asio;
using tcp = boost::asio::ip::tcp;
using testing::Answer;
using testing::Decode;
using testing::MsgpackValue;
using testing::UpgradeStatus;
using testing::WsClient;
using testing_util::FakePolicyModel;

constexpr char kClientToken[] = "openpi-client-token-0123456789abcdef";
constexpr char kAdminToken[] = "openpi-admin-token-0123456789abcdef";

std::string MappingFile() {
  return std::string(GCVLA_SOURCE_DIR) + "/deploy/openpi/libero.json";
}

// LIBERO observation `k` of an episode (state differs per step).
MsgpackValue Observation(int k) {
  MsgpackValue obs = testing::LiberoObservation(32, 32);
  std::vector<float> state;
  for (int i = 0; i < 8; ++i) state.push_back(0.01f * (k + 1) * (i + 1));
  obs.Set("observation/state", testing::Float32Array(state));
  return obs;
}

class OpenpiFrontDoorTest : public ::testing::Test {
 protected:
  static PolicyServer::Options Options() {
    PolicyServer::Options options;
    options.transport.listen_address = "127.0.0.1:0";
    options.health.metrics_address.clear();
    options.openpi.listen_address = "127.0.0.1:0";
    options.openpi.mapping_file = MappingFile();
    options.openpi.max_message_bytes = 64 << 10;
    return options;
  }
  void Start(const PolicyServer::Options& options) {
    server_ = testing_util::StartFakeServer(options, &model_);
    ASSERT_NE(server_, nullptr);
    ASSERT_TRUE(server_->Warmup().ok());
    ASSERT_GT(server_->openpi_port(), 0);
  }
  int port() const { return server_->openpi_port(); }
  std::unique_ptr<v1::PolicyService::Stub> Stub() const {
    return v1::PolicyService::NewStub(
        grpc::CreateChannel(absl::StrCat("127.0.0.1:", server_->port()),
                            grpc::InsecureChannelCredentials()));
  }
  // The gcvla_requests_total{rpc="openpi",code=...} line of the metrics.
  std::string RequestsLine(const char* code) const {
    const std::string text = server_->MetricsText();
    const std::string key = absl::StrCat(
        "gcvla_requests_total{rpc=\"openpi\",code=\"", code, "\"} ");
    const size_t at = text.find(key);
    if (at == std::string::npos) return "";
    return text.substr(at, text.find('\n', at) - at);
  }

  FakePolicyModel* model_ = nullptr;
  std::unique_ptr<PolicyServer> server_;
};

TEST_F(OpenpiFrontDoorTest, MetadataOnConnect) {
  Start(Options());
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  bool binary = false;
  const Answer meta = Decode(client.Receive(&binary));
  EXPECT_TRUE(binary);
  EXPECT_EQ(meta.str("server"), "gcvla-serve");
  EXPECT_EQ(meta.str("protocol"), "openpi-websocket");
  EXPECT_EQ(meta.str("mapping"), "libero");
  EXPECT_EQ(meta.str("fingerprint"), testing_util::kFingerprint);
  EXPECT_EQ(meta.at("action_horizon")->via.u64, 10u);
  EXPECT_EQ(meta.at("action_dims")->via.array.size, 7u);
  EXPECT_TRUE(absl::StartsWith(meta.str("episode_id"), "openpi-"));
}

TEST_F(OpenpiFrontDoorTest, ActionsEqualGrpcsForTheSameEpisodeToTheFloat) {
  Start(Options());
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  client.Receive();  // metadata
  absl::StatusOr<OpenpiMapping> mapping = OpenpiMapping::Load(MappingFile());
  ASSERT_TRUE(mapping.ok());
  absl::StatusOr<v1::ModelInfo> info = server_->models().Info({});
  ASSERT_TRUE(info.ok());
  absl::StatusOr<ObservationDecoder> decoder =
      ObservationDecoder::Create(*mapping, *info, {});
  ASSERT_TRUE(decoder.ok());
  auto stub = Stub();
  v1::ActResponse previous;
  for (int k = 0; k < 4; ++k) {
    MsgpackValue obs = Observation(k);
    if (k == 0) obs.Set("episode_id", MsgpackValue::Str("replay-episode-1"));
    const std::string bytes = testing::Pack(obs);
    client.Send(bytes);
    bool binary = false;
    const Answer answer = Decode(client.Receive(&binary));
    ASSERT_TRUE(binary) << answer.bytes;
    EXPECT_EQ(answer.str("episode_id"), "replay-episode-1");
    EXPECT_EQ(answer.at("step")->via.u64, uint64_t(k));
    // The same observation over gRPC, with the episode's state so far.
    v1::ActRequest request;
    request.set_episode_id("replay-episode-1");
    *request.mutable_observation() = decoder->Decode(bytes)->observation;
    if (k > 0) *request.mutable_state() = previous.next_state();
    v1::ActResponse grpc_answer;
    ASSERT_TRUE(
        testing_util::CallAct(*stub, request, &grpc_answer, 10000).ok());
    const NdArrayView actions = answer.actions();
    ASSERT_EQ(actions.shape, (std::vector<int64_t>{10, 7}));
    const int width = grpc_answer.actions().action_dim();
    for (int h = 0; h < 10; ++h) {
      for (int j = 0; j < 7; ++j) {
        ASSERT_EQ(static_cast<float>(actions.Item(h * 7 + j)),
                  grpc_answer.actions().values(h * width + j))
            << "step " << k << " row " << h << " dim " << j;
      }
    }
    previous = grpc_answer;
  }
  EXPECT_EQ(RequestsLine("OK"),
            "gcvla_requests_total{rpc=\"openpi\",code=\"OK\"} 4");
}

TEST_F(OpenpiFrontDoorTest, AnErrorFrameLeavesTheConnectionAndEpisodeUsable) {
  Start(Options());
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  client.Receive();
  client.Send(testing::Pack(Observation(0)));
  const Answer first = Decode(client.Receive());
  MsgpackValue bad = Observation(1);
  bad.Set("observation/state",
          testing::NdArray("<i2", {8}, std::string(16, '\0')));
  client.Send(testing::Pack(bad));
  bool binary = true;
  const std::string error = client.Receive(&binary);
  EXPECT_FALSE(binary);
  EXPECT_EQ(error,
            "INVALID_ARGUMENT: observation/state: dtype \"<i2\" is not "
            "allowed (allowed: <f4, <f8)");
  // "episode_id" on a later step is refused, naming the key.
  MsgpackValue late_id = Observation(1);
  late_id.Set("episode_id", MsgpackValue::Str("another"));
  client.Send(testing::Pack(late_id));
  EXPECT_THAT(client.Receive(&binary),
              ::testing::StartsWith("INVALID_ARGUMENT: episode_id: "));
  client.Send(testing::Pack(Observation(1)));
  const Answer next = Decode(client.Receive(&binary));
  ASSERT_TRUE(binary);
  EXPECT_EQ(next.at("step")->via.u64, 1u);
  EXPECT_EQ(next.str("episode_id"), first.str("episode_id"));
  EXPECT_EQ(RequestsLine("INVALID_ARGUMENT"),
            "gcvla_requests_total{rpc=\"openpi\",code=\"INVALID_ARGUMENT\"} 2");
}

TEST_F(OpenpiFrontDoorTest, ResetStartsANewEpisode) {
  Start(Options());
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  client.Receive();
  client.Send(testing::Pack(Observation(0)));
  const Answer a0 = Decode(client.Receive());
  client.Send(testing::Pack(Observation(1)));
  EXPECT_EQ(Decode(client.Receive()).at("step")->via.u64, 1u);
  MsgpackValue reset = Observation(2);
  reset.Set("reset", MsgpackValue::Bool(true));
  client.Send(testing::Pack(reset));
  const Answer r = Decode(client.Receive());
  EXPECT_EQ(r.at("step")->via.u64, 0u);
  EXPECT_NE(r.str("episode_id"), a0.str("episode_id"));
  client.Send(testing::Pack(Observation(3)));
  const Answer after = Decode(client.Receive());
  EXPECT_EQ(after.at("step")->via.u64, 1u);
  EXPECT_EQ(after.str("episode_id"), r.str("episode_id"));
}

TEST_F(OpenpiFrontDoorTest, UpgradesWithoutAGoodTokenAreRefused) {
  const std::string tokens =
      ::testing::TempDir() + "/openpi_tokens_" +
      std::to_string(::testing::UnitTest::GetInstance()->random_seed());
  std::ofstream(tokens) << kClientToken << " client tenant=sim\n"
                        << kAdminToken << " admin\n";
  ASSERT_EQ(chmod(tokens.c_str(), 0600), 0);
  PolicyServer::Options options = Options();
  options.security.auth_token_file = tokens;
  Start(options);
  for (const std::string& header :
       {std::string(), std::string("Api-Key wrong-token-0123456789abcdef"),
        std::string("Basic abc")}) {
    EXPECT_FALSE(WsClient(port(), header).connected());
    EXPECT_EQ(UpgradeStatus(port(), header), http::status::unauthorized)
        << header;
  }
  const std::string admin = absl::StrCat("Api-Key ", kAdminToken);
  EXPECT_FALSE(WsClient(port(), admin).connected());
  EXPECT_EQ(UpgradeStatus(port(), admin), http::status::forbidden);
  for (const char* scheme : {"Api-Key ", "Bearer "}) {
    WsClient client(port(), absl::StrCat(scheme, kClientToken));
    ASSERT_TRUE(client.connected()) << scheme;
    client.Receive();
    client.Send(testing::Pack(Observation(0)));
    bool binary = false;
    client.Receive(&binary);
    EXPECT_TRUE(binary);
  }
  const std::string text = server_->MetricsText();
  EXPECT_THAT(
      text,
      ::testing::HasSubstr(
          "gcvla_openpi_connections_total{outcome=\"unauthenticated\"} 6"));
  EXPECT_THAT(text,
              ::testing::HasSubstr(
                  "gcvla_openpi_connections_total{outcome=\"forbidden\"} 2"));
  std::remove(tokens.c_str());
}

TEST_F(OpenpiFrontDoorTest, SixteenConnectionsBatchTogether) {
  PolicyServer::Options options = Options();
  options.scheduling.num_workers = 1;
  options.batching.max_batch_size = 16;
  Start(options);
  std::vector<std::unique_ptr<WsClient>> clients;
  for (int c = 0; c < 16; ++c) {
    clients.push_back(std::make_unique<WsClient>(port()));
    ASSERT_TRUE(clients.back()->connected());
    clients.back()->Receive();
  }
  // The first observation holds the one worker; the other 15 queue.
  model_->Hold();
  clients[0]->Send(testing::Pack(Observation(0)));
  ASSERT_TRUE(model_->AwaitHeldBatches(1, absl::Seconds(60)));
  for (int c = 1; c < 16; ++c) clients[c]->Send(testing::Pack(Observation(c)));
  const absl::Time give_up = absl::Now() + absl::Seconds(60);
  while (server_->queue_depth() < 15 && absl::Now() < give_up) {
    absl::SleepFor(absl::Milliseconds(1));  // polls a condition; no timing
  }
  ASSERT_EQ(server_->queue_depth(), 15u);
  model_->Release();
  uint64_t largest = 0;
  for (int c = 0; c < 16; ++c) {
    const Answer a = Decode(clients[c]->Receive());
    largest = std::max<uint64_t>(
        largest, FindKey(*a.at("server_timing"), "batch_size")->via.u64);
  }
  EXPECT_EQ(largest, 15u);
  EXPECT_THAT(model_->batch_sizes(), ::testing::Contains(15));
}

TEST_F(OpenpiFrontDoorTest, AMessageOverTheBoundClosesWith1009) {
  Start(Options());  // 64 KiB
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  client.Receive();
  client.Send(testing::Pack(testing::LiberoObservation(256, 256)));
  beast::error_code ec;
  client.Receive(nullptr, &ec);
  EXPECT_EQ(ec, websocket::error::closed);
  EXPECT_EQ(client.reason().code, websocket::close_code::too_big);
  EXPECT_THAT(std::string(client.reason().reason.c_str()),
              ::testing::HasSubstr("--openpi_max_message_bytes"));
}

TEST_F(OpenpiFrontDoorTest, HealthzAndPlainHttp) {
  Start(Options());
  auto get = [this](const std::string& target) {
    net::io_context io;
    beast::tcp_stream stream(io);
    tcp::resolver resolver(io);
    stream.connect(resolver.resolve("127.0.0.1", std::to_string(port())));
    http::request<http::empty_body> request(http::verb::get, target, 11);
    request.set(http::field::host, "127.0.0.1");
    http::write(stream, request);
    beast::flat_buffer buffer;
    http::response<http::string_body> response;
    http::read(stream, buffer, response);
    return response;
  };
  const auto health = get("/healthz");
  EXPECT_EQ(health.result(), http::status::ok);
  EXPECT_EQ(health.body(), "ok\n");
  EXPECT_EQ(get("/").result(), http::status::upgrade_required);
  EXPECT_EQ(get("/metrics").result(), http::status::not_found);
}

TEST_F(OpenpiFrontDoorTest, DrainClosesIdleWebsocketsWith1001) {
  Start(Options());
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  client.Receive();
  client.Send(testing::Pack(Observation(0)));
  client.Receive();
  // The client reads while the server drains: it answers the close.
  std::thread drain([this] { server_->Drain(absl::Seconds(30)); });
  beast::error_code ec;
  client.Receive(nullptr, &ec);
  drain.join();
  EXPECT_EQ(ec, websocket::error::closed);
  EXPECT_EQ(client.reason().code, websocket::close_code::going_away);
}

TEST_F(OpenpiFrontDoorTest, ConnectionsOverTheBoundAreRefused503) {
  PolicyServer::Options options = Options();
  options.openpi.max_connections = 2;
  Start(options);
  WsClient a(port()), b(port());
  ASSERT_TRUE(a.connected());
  ASSERT_TRUE(b.connected());
  a.Receive();  // the metadata comes after the server counted the websocket
  b.Receive();
  EXPECT_EQ(UpgradeStatus(port(), ""), http::status::service_unavailable);
  EXPECT_THAT(server_->MetricsText(),
              ::testing::HasSubstr(
                  "gcvla_openpi_connections_total{outcome=\"over_limit\"} 1"));
  EXPECT_THAT(server_->MetricsText(),
              ::testing::HasSubstr("gcvla_openpi_connections 2"));
}

TEST_F(OpenpiFrontDoorTest, AnIdleWebsocketIsClosedWith1001) {
  PolicyServer::Options options = Options();
  options.service.stream_idle_timeout_ms = 50;
  Start(options);
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  client.Receive();
  beast::error_code ec;
  client.Receive(nullptr, &ec);  // returns when the server closes
  EXPECT_EQ(ec, websocket::error::closed);
  EXPECT_EQ(client.reason().code, websocket::close_code::going_away);
  EXPECT_THAT(std::string(client.reason().reason.c_str()),
              ::testing::StartsWith("idle timeout: no message for 50ms"));
}

TEST_F(OpenpiFrontDoorTest, ATextFrameIsAnErrorNotAnObservation) {
  Start(Options());
  WsClient client(port());
  ASSERT_TRUE(client.connected());
  client.Receive();
  client.SendText("{\"prompt\": \"hi\"}");
  bool binary = true;
  EXPECT_EQ(client.Receive(&binary),
            "INVALID_ARGUMENT: observation: expected a binary msgpack "
            "frame, got text");
  EXPECT_FALSE(binary);
  client.Send(testing::Pack(Observation(0)));
  client.Receive(&binary);
  EXPECT_TRUE(binary);
}

TEST(OpenpiFrontDoorStartTest, BadFlagsFailStartNamingTheFlag) {
  PolicyServer::Options options;
  options.transport.listen_address = "127.0.0.1:0";
  options.health.metrics_address.clear();
  options.openpi.listen_address = "127.0.0.1:0";
  absl::Status status =
      PolicyServer::Start(options, testing_util::MakeFakeModel()).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(),
              ::testing::HasSubstr("--openpi_mapping is required"));
  const std::string mapping = ::testing::TempDir() + "/openpi_bad_mapping.json";
  std::ofstream(mapping)
      << R"({"name":"x","prompt":{"key":"p"},"images":[{"key":"i","slot":"head"}],
             "state":{"key":"s","index":[0,1,2,3,4,5,6,7,8]}})";
  options.openpi.mapping_file = mapping;
  status = PolicyServer::Start(options, testing_util::MakeFakeModel()).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(status.message(),
              ::testing::HasSubstr(absl::StrCat(
                  "--openpi_mapping: ", mapping,
                  ": state.index: 9 entries, more than the model's "
                  "state_dim 8")));
  options.openpi.mapping_file = MappingFile();
  options.openpi.listen_address = "127.0.0.1:99999";
  status = PolicyServer::Start(options, testing_util::MakeFakeModel()).status();
  EXPECT_THAT(status.message(), ::testing::HasSubstr("--openpi_listen"));
  std::remove(mapping.c_str());
}

}  // namespace
}  // namespace gcvla::openpi

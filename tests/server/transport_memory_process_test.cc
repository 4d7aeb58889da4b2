// The gcvla_server binary under the two memory triggers of issue 28 item 3.
// (a) Eight 4 MiB ActRequests at once, each an observation of ~two million
// empty `images` entries (bytes 12 00), without a token, to a server with a
// token file: all UNAUTHENTICATED, none parsed (the token is checked at the
// transport), and the peak resident size stays within 64 MiB of idle.
// (b) 64 StreamActions streams on each of three connections, each stream
// answered once for a 3.9 MiB message (an unknown field pads it) and left
// idle: the streams keep no message, so the resident size stays within
// 64 MiB of idle; and idle streams are closed after --stream_idle_timeout_s,
// DEADLINE_EXCEEDED "stream idle timeout", counted. And past
// --grpc_memory_quota_mib, streams are reset rather than buffered.
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/synchronization/blocking_counter.h"
#include "client/grpc_status.h"
#include "client/retry_policy.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "gmock/gmock.h"
#include "tests/testing/raw_http.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/server_process.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

constexpr char kToken[] = "transport-memory-test-token-0123456789";
constexpr int64_t kMessageBytes = int64_t{4} << 20;  // --max_message_bytes
constexpr int64_t kSlackKib = 64 << 10;              // the 64 MiB

// `field` of /proc/<pid>/status ("VmHWM:") in KiB, or -1.
int64_t StatusKib(pid_t pid, const std::string& field) {
  std::ifstream status("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind(field, 0) == 0) return std::stoll(line.substr(field.size()));
  }
  return -1;
}

// Sets the process's peak resident size (VmHWM) to its current one, so
// that VmHWM afterwards is the peak of what follows; false if refused.
bool ResetPeakResident(pid_t pid) {
  std::ofstream clear_refs("/proc/" + std::to_string(pid) + "/clear_refs");
  clear_refs << "5";
  clear_refs.flush();
  return clear_refs.good();
}

// The value of the series `series` (name and labels, exactly as exported)
// in a /metrics answer; -1 when absent.
double SeriesValue(const std::string& text, const std::string& series) {
  const size_t at = text.find("\n" + series + " ");
  if (at == std::string::npos) return -1;
  return std::atof(text.c_str() + at + series.size() + 2);
}

void PutVarint(uint64_t value, std::string* out) {
  while (value >= 0x80) {
    out->push_back(static_cast<char>((value & 0x7f) | 0x80));
    value >>= 7;
  }
  out->push_back(static_cast<char>(value));
}

// ActRequest.observation (field 2) holding `entries` empty
// Observation.images (field 2) entries: bytes 12 00 each.
std::string EmptyImagesActRequest(int64_t entries) {
  std::string out = "\x12";
  PutVarint(2 * entries, &out);
  out.reserve(out.size() + 2 * entries);
  for (int64_t i = 0; i < entries; ++i) out.append("\x12\x00", 2);
  return out;
}

// `request` with an unknown length-delimited field (number 1000) that
// brings it to `bytes` on the wire.
v1::ActRequest PaddedTo(const v1::ActRequest& request, int64_t bytes) {
  std::string wire = request.SerializeAsString();
  std::string tag;
  PutVarint((1000 << 3) | 2, &tag);
  const int64_t padding =
      bytes - int64_t(wire.size()) - int64_t(tag.size()) - 4;
  wire += tag;
  PutVarint(padding, &wire);
  wire.append(padding, 'p');
  v1::ActRequest padded;
  EXPECT_TRUE(padded.ParseFromString(wire));
  return padded;
}

class Server {
 public:
  explicit Server(const std::vector<std::string>& flags)
      : process_(GCVLA_SERVER_BINARY, flags) {}

  // Waits until it serves; `token` goes with every call made here.
  void WaitServing(const std::string& token = "") {
    ASSERT_TRUE(process_.started());
    token_ = token;
    channel_ = grpc::CreateChannel(process_.address(),
                                   grpc::InsecureChannelCredentials());
    ASSERT_TRUE(channel_->WaitForConnected(std::chrono::system_clock::now() +
                                           std::chrono::seconds(60)));
    grpc::ClientContext context;
    Prepare(&context, 30);
    const grpc::Status status =
        v1::PolicyService::NewStub(channel_)->GetModelInfo(&context, {},
                                                           &info_);
    ASSERT_TRUE(status.ok()) << status.error_message();
  }
  void Prepare(grpc::ClientContext* context, int seconds) const {
    context->set_deadline(std::chrono::system_clock::now() +
                          std::chrono::seconds(seconds));
    if (!token_.empty()) {
      context->AddMetadata("authorization", std::string("Bearer ") + token_);
    }
  }
  // One minimal Act call on channel().
  grpc::Status ActOnce(const std::string& episode_id) const {
    grpc::ClientContext context;
    Prepare(&context, 30);
    v1::ActResponse response;
    return v1::PolicyService::NewStub(channel_)->Act(
        &context, testing_util::MinimalActRequest(info_, episode_id),
        &response);
  }
  // A channel of its own connection.
  std::shared_ptr<grpc::Channel> NewConnection(int index) const {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
    args.SetInt("gcvla.test.connection", index);
    return grpc::CreateCustomChannel(process_.address(),
                                     grpc::InsecureChannelCredentials(), args);
  }
  double Metric(const std::string& series) const {
    const std::string& address = process_.metrics_address();
    const int port = std::atoi(address.c_str() + address.rfind(':') + 1);
    return SeriesValue(testing_util::HttpRequest(port, "GET", "/metrics").body,
                       series);
  }
  pid_t pid() const { return process_.pid(); }
  const v1::ModelInfo& info() const { return info_; }
  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }

 private:
  testing_util::ServerProcess process_;
  std::string token_;
  std::shared_ptr<grpc::Channel> channel_;
  v1::ModelInfo info_;
};

TEST(TransportMemoryProcessTest,
     UnauthenticatedHugeRequestsAreRefusedUnparsed) {
  const std::string tokens = ::testing::TempDir() + "gcvla_transport_tokens." +
                             std::to_string(getpid());
  std::ofstream(tokens) << kToken << " client\n";
  ASSERT_EQ(chmod(tokens.c_str(), 0600), 0);
  Server server({"--auth_token_file=" + tokens});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing(kToken));
  // The transport's check does not refuse a known token: one request
  // parsed and answered.
  const grpc::Status with_token = server.ActOnce("with-token");
  ASSERT_TRUE(with_token.ok()) << with_token.error_message();
  ASSERT_EQ(server.Metric("gcvla_act_requests_parsed_total"), 1);

  // About two million entries, the whole message within 4 MiB.
  const std::string trigger = EmptyImagesActRequest((kMessageBytes - 6) / 2);
  ASSERT_LE(int64_t(trigger.size()), kMessageBytes);
  const int64_t idle_kib = StatusKib(server.pid(), "VmRSS:");
  ASSERT_TRUE(ResetPeakResident(server.pid()));
  constexpr int kAtOnce = 8;
  grpc::GenericStub stub(server.channel());
  const grpc::Slice slice(trigger);
  const grpc::ByteBuffer request(&slice, 1);
  std::vector<grpc::ClientContext> contexts(kAtOnce);
  std::vector<grpc::ByteBuffer> responses(kAtOnce);
  std::vector<grpc::Status> statuses(kAtOnce);
  absl::BlockingCounter answered(kAtOnce);
  for (int i = 0; i < kAtOnce; ++i) {
    contexts[i].set_deadline(std::chrono::system_clock::now() +
                             std::chrono::seconds(60));
    stub.UnaryCall(&contexts[i], "/gcvla.v1.PolicyService/Act",
                   grpc::StubOptions(), &request, &responses[i],
                   [&, i](grpc::Status status) {
                     statuses[i] = std::move(status);
                     answered.DecrementCount();
                   });
  }
  answered.Wait();
  const int64_t peak_kib = StatusKib(server.pid(), "VmHWM:");
  for (const grpc::Status& status : statuses) {
    EXPECT_EQ(status.error_code(), grpc::StatusCode::UNAUTHENTICATED)
        << status.error_message();
    EXPECT_EQ(status.error_message(),
              "authorization: missing; send metadata `authorization: Bearer "
              "<token>`");
  }
  EXPECT_EQ(server.Metric("gcvla_act_requests_parsed_total"), 1);
  EXPECT_EQ(server.Metric(
                "gcvla_requests_total{rpc=\"Act\",code=\"UNAUTHENTICATED\"}"),
            kAtOnce);
  EXPECT_LT(peak_kib - idle_kib, kSlackKib)
      << "idle " << idle_kib << " KiB, peak " << peak_kib << " KiB";
  std::fprintf(stderr, "trigger (a): idle %lld KiB, peak %lld KiB\n",
               static_cast<long long>(idle_kib),
               static_cast<long long>(peak_kib));
  unlink(tokens.c_str());
}

// One answered 3.9 MiB message on each of `per_connection` streams of each
// of `connections` connections, the streams left open (returned with their
// contexts, which must outlive them).
struct OpenStreams {
  std::vector<std::shared_ptr<grpc::Channel>> channels;
  std::vector<std::unique_ptr<v1::PolicyService::Stub>> stubs;
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  std::vector<std::unique_ptr<
      grpc::ClientReaderWriter<v1::ActRequest, v1::ActResponse>>>
      streams;
};

// `message_bytes` 0: the minimal request, unpadded.
void OpenAnsweredStreams(const Server& server, int connections,
                         int per_connection, int64_t message_bytes,
                         int stream_deadline_s, OpenStreams* open) {
  const v1::ActRequest minimal =
      testing_util::MinimalActRequest(server.info(), "idle-stream");
  const v1::ActRequest padded =
      message_bytes == 0 ? minimal : PaddedTo(minimal, message_bytes);
  for (int c = 0; c < connections; ++c) {
    open->channels.push_back(server.NewConnection(c));
    open->stubs.push_back(v1::PolicyService::NewStub(open->channels.back()));
    for (int s = 0; s < per_connection; ++s) {
      open->contexts.push_back(std::make_unique<grpc::ClientContext>());
      server.Prepare(open->contexts.back().get(), stream_deadline_s);
      open->streams.push_back(
          open->stubs.back()->StreamActions(open->contexts.back().get()));
      ASSERT_TRUE(open->streams.back()->Write(padded));
      v1::ActResponse response;
      ASSERT_TRUE(open->streams.back()->Read(&response))
          << "connection " << c << " stream " << s;
      ASSERT_EQ(response.actions().horizon(), server.info().action_horizon());
    }
  }
}

TEST(TransportMemoryProcessTest, IdleStreamsKeepNoMessageOnceAnswered) {
  Server server({"--stream_idle_timeout_s=3600"});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  const int64_t idle_kib = StatusKib(server.pid(), "VmRSS:");
  ASSERT_TRUE(ResetPeakResident(server.pid()));
  constexpr int kConnections = 3;
  constexpr int kStreams = 64;  // --max_concurrent_streams
  OpenStreams open;
  ASSERT_NO_FATAL_FAILURE(
      OpenAnsweredStreams(server, kConnections, kStreams,
                          kMessageBytes - kMessageBytes / 40,  // ~3.9 MiB
                          600, &open));
  const int64_t held_kib = StatusKib(server.pid(), "VmRSS:");
  const int64_t peak_kib = StatusKib(server.pid(), "VmHWM:");
  EXPECT_EQ(server.Metric("gcvla_act_requests_parsed_total"),
            kConnections * kStreams);
  EXPECT_EQ(server.Metric("gcvla_stream_idle_closes_total"), 0);
  EXPECT_LT(held_kib - idle_kib, kSlackKib)
      << "idle " << idle_kib << " KiB, held " << held_kib << " KiB";
  EXPECT_LT(peak_kib - idle_kib, kSlackKib)
      << "idle " << idle_kib << " KiB, peak " << peak_kib << " KiB";
  std::fprintf(
      stderr, "trigger (b): idle %lld KiB, held %lld KiB, peak %lld KiB\n",
      static_cast<long long>(idle_kib), static_cast<long long>(held_kib),
      static_cast<long long>(peak_kib));
  for (auto& context : open.contexts) context->TryCancel();
}

TEST(TransportMemoryProcessTest, IdleStreamsAreClosedAfterTheTimeout) {
  Server server({"--stream_idle_timeout_s=1"});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  constexpr int kConnections = 2;
  constexpr int kStreams = 4;
  OpenStreams open;
  // Each stream answered once: the timer restarts with each read.
  ASSERT_NO_FATAL_FAILURE(
      OpenAnsweredStreams(server, kConnections, kStreams, 0, 120, &open));
  // The next read ends when the server closes the stream (a hang guard:
  // the streams' 120 s deadline, which would read "Deadline Exceeded").
  for (auto& stream : open.streams) {
    v1::ActResponse response;
    EXPECT_FALSE(stream->Read(&response));
    const grpc::Status status = stream->Finish();
    EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
    EXPECT_THAT(status.error_message(),
                HasSubstr("stream idle timeout: no message for 1s "
                          "(--stream_idle_timeout_s)"));
  }
  EXPECT_EQ(server.Metric("gcvla_stream_idle_closes_total"),
            kConnections * kStreams);
  EXPECT_EQ(server.Metric("gcvla_requests_total{rpc=\"StreamActions\",code="
                          "\"DEADLINE_EXCEEDED\"}"),
            kConnections * kStreams);
}

// --grpc_memory_quota_mib is gRPC's soft bound: past it gRPC sheds load,
// resetting streams (RST_STREAM ENHANCE_YOUR_CALM: RESOURCE_EXHAUSTED at
// the client) or closing connections (GOAWAY: UNAVAILABLE), both of which
// gcvla_client retries. 192 streams sending 3.9 MiB at once offer ~750 MiB
// against 16 MiB: some are shed, every other one is answered, and the
// server serves on. (The peak resident size is printed, not bounded: the
// quota counts gRPC's buffers, not the parsed messages.)
TEST(TransportMemoryProcessTest, PastTheMemoryQuotaStreamsAreShedRetryably) {
  Server server({"--grpc_memory_quota_mib=16"});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  const int64_t idle_kib = StatusKib(server.pid(), "VmRSS:");
  ASSERT_TRUE(ResetPeakResident(server.pid()));
  const v1::ActRequest padded =
      PaddedTo(testing_util::MinimalActRequest(server.info(), "at-once"),
               kMessageBytes - kMessageBytes / 40);
  constexpr int kConnections = 3;
  constexpr int kStreams = 64;
  std::vector<std::unique_ptr<v1::PolicyService::Stub>> stubs;
  for (int c = 0; c < kConnections; ++c) {
    stubs.push_back(v1::PolicyService::NewStub(server.NewConnection(c)));
  }
  std::atomic<int> answered{0}, shed{0}, other{0};
  std::vector<std::thread> senders;
  for (int i = 0; i < kConnections * kStreams; ++i) {
    senders.emplace_back([&, i] {
      grpc::ClientContext context;
      server.Prepare(&context, 120);
      auto stream = stubs[i % kConnections]->StreamActions(&context);
      v1::ActResponse response;
      if (stream->Write(padded) && stream->Read(&response)) {
        ++answered;
        context.TryCancel();
        return;
      }
      const absl::Status status = client::ToAbslStatus(stream->Finish());
      if (client::IsRetryable(status)) {
        ++shed;
      } else {
        ++other;
        ADD_FAILURE() << status;
      }
    });
  }
  for (std::thread& sender : senders) sender.join();
  const int64_t peak_kib = StatusKib(server.pid(), "VmHWM:");
  EXPECT_GT(shed, 0);
  EXPECT_EQ(answered + shed, kConnections * kStreams);
  EXPECT_EQ(other, 0);
  const grpc::Status after = server.ActOnce("after");
  EXPECT_TRUE(after.ok()) << after.error_message();
  std::fprintf(stderr,
               "quota 16 MiB: %d answered, %d shed; idle %lld KiB, peak "
               "%lld KiB\n",
               answered.load(), shed.load(), static_cast<long long>(idle_kib),
               static_cast<long long>(peak_kib));
}

}  // namespace
}  // namespace gcvla

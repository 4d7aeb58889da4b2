// The gcvla_server binary against a client that edits its EpisodeState,
// sends a 1 MiB episode id, or a 200 MB POST to the metrics port (issue 12,
// items 2, 6 and 7): each with the exact trigger of the hostile-input run.
#include <arpa/inet.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <openssl/evp.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <string>
#include <thread>
#include <vector>

#include "gcvla/v1/policy.grpc.pb.h"
#include "gmock/gmock.h"
#include "server/read_file.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/server_process.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

constexpr int64_t kInt64Max = std::numeric_limits<int64_t>::max();

std::string TempPath(const std::string& stem) {
  char path[256];
  std::snprintf(path, sizeof(path), "/tmp/gcvla_%s_XXXXXX", stem.c_str());
  const int fd = mkstemp(path);
  if (fd >= 0) close(fd);
  return path;
}

// The whole file; empty when it cannot be read.
std::string ReadFile(const std::string& path) {
  return ReadFileToString(path).value_or("");
}

int64_t RssKib(pid_t pid) {
  std::ifstream status("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  }
  return -1;
}

std::string Sha256(const std::string& bytes) {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int size = 0;
  EVP_Digest(bytes.data(), bytes.size(), digest, &size, EVP_sha256(), nullptr);
  return std::string(reinterpret_cast<char*>(digest), size);
}

void PutLe(uint64_t value, int bytes, std::string* out) {
  for (int i = 0; i < bytes; ++i)
    out->push_back(char((value >> (8 * i)) & 0xff));
}

// What an attacker who read server/episode_state_codec.h does to a real
// version-2 next_state: set step and h_flow[0], then recompute the sha256
// tag over the episode id and the edited bytes. `unsigned_header` also
// marks it unsigned (auth 0, key id 0).
std::string Forge(std::string blob, const std::string& episode_id, int64_t step,
                  float h_flow_0, bool unsigned_header = false) {
  const size_t fingerprint_bytes = static_cast<unsigned char>(blob[12]) |
                                   (static_cast<unsigned char>(blob[13]) << 8);
  const size_t step_at = 14 + fingerprint_bytes;
  blob.resize(blob.size() - 32);
  if (unsigned_header) blob.replace(6, 6, std::string(6, '\0'));
  std::string step_bytes;
  PutLe(uint64_t(step), 8, &step_bytes);
  blob.replace(step_at, 8, step_bytes);
  std::memcpy(&blob[step_at + 12], &h_flow_0, 4);
  std::string bound;
  PutLe(episode_id.size(), 4, &bound);
  return blob + Sha256(bound + episode_id + blob);
}

class Replica {
 public:
  explicit Replica(const std::vector<std::string>& args)
      : stderr_path_(TempPath("stderr")),
        process_(GCVLA_SERVER_BINARY, args, stderr_path_) {}
  ~Replica() { std::remove(stderr_path_.c_str()); }

  // Waits (up to ~30 s) until the server answers GetModelInfo.
  void WaitServing() {
    ASSERT_TRUE(process_.started());
    stub_ = v1::PolicyService::NewStub(grpc::CreateChannel(
        process_.address(), grpc::InsecureChannelCredentials()));
    const grpc::Status status = testing_util::AwaitModelInfo(*stub_, &info_);
    ASSERT_TRUE(status.ok()) << status.error_message();
  }

  v1::ActRequest Request(const std::string& episode_id,
                         const std::string& state) const {
    v1::ActRequest request = testing_util::MinimalActRequest(info_, episode_id);
    request.mutable_state()->set_blob(state);
    return request;
  }

  grpc::Status Act(const std::string& episode_id, const std::string& state,
                   v1::ActResponse* response) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(30));
    return stub_->Act(&context, Request(episode_id, state), response);
  }

  std::string Stderr() const { return ReadFile(stderr_path_); }
  const testing_util::ServerProcess& process() const { return process_; }
  int metrics_port() const {
    const std::string& address = process_.metrics_address();
    return std::stoi(address.substr(address.rfind(':') + 1));
  }

 private:
  const std::string stderr_path_;
  testing_util::ServerProcess process_;
  std::unique_ptr<v1::PolicyService::Stub> stub_;
  v1::ModelInfo info_;
};

void ExpectRefused(const grpc::Status& status, grpc::StatusCode code,
                   const std::string& message) {
  EXPECT_EQ(status.error_code(), code) << status.error_message();
  EXPECT_THAT(status.error_message(), HasSubstr(message));
}

// A key file both replicas read: two keys, the first signs.
std::string WriteKeyFile() {
  const std::string path = TempPath("state_keys");
  std::ofstream(path) << "# test keys\n"
                      << std::string(64, 'a') << "\n"
                      << std::string(64, 'b') << "\n";
  chmod(path.c_str(), 0600);
  return path;
}

TEST(EpisodeStateProcessTest, ForgedStateWithRecomputedChecksumIsRefused) {
  Replica server({});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  EXPECT_THAT(server.Stderr(),
              HasSubstr("gcvla_server: episode states are integrity-checked "
                        "only (sha256), not authenticated"));
  v1::ActResponse first;
  ASSERT_TRUE(server.Act("forge", "", &first).ok());
  const std::string state = first.next_state().blob();

  v1::ActResponse response;
  ExpectRefused(
      server.Act("forge", Forge(state, "forge", kInt64Max, 3e38f), &response),
      grpc::StatusCode::INVALID_ARGUMENT,
      "state.blob: step 9223372036854775807 is outside [0, 1000000000)");
  ExpectRefused(server.Act("forge", Forge(state, "forge", 1, 3e38f), &response),
                grpc::StatusCode::INVALID_ARGUMENT,
                "state.blob: h_flow[0] = 3e+38 is outside [-10000, 10000]");
  // The same edit as a version-1 blob, its sha256 recomputed.
  std::string v1 = "GCES";
  PutLe(1, 2, &v1);
  PutLe(first.model_fingerprint().size(), 2, &v1);
  v1 += first.model_fingerprint();
  PutLe(uint64_t(kInt64Max), 8, &v1);
  PutLe(0, 4, &v1);
  ExpectRefused(server.Act("forge", v1 + Sha256(v1), &response),
                grpc::StatusCode::FAILED_PRECONDITION,
                "state.blob: episode state version 1");
  // The real state still continues the episode.
  ASSERT_TRUE(server.Act("forge", state, &response).ok());
  EXPECT_EQ(response.step(), 1);
}

TEST(EpisodeStateProcessTest, ReplicasSharingTheKeyFileContinueEachOther) {
  const std::string key_file = WriteKeyFile();
  Replica a({"--state_key_file=" + key_file});
  Replica b({"--state_key_file=" + key_file});
  ASSERT_NO_FATAL_FAILURE(a.WaitServing());
  ASSERT_NO_FATAL_FAILURE(b.WaitServing());
  std::remove(key_file.c_str());
  EXPECT_THAT(a.Stderr(), HasSubstr("gcvla_server: episode states are signed "
                                    "with HMAC-SHA256 key id "));

  v1::ActResponse step0, step1, step2;
  ASSERT_TRUE(a.Act("shared", "", &step0).ok());
  const grpc::Status on_b = b.Act("shared", step0.next_state().blob(), &step1);
  ASSERT_TRUE(on_b.ok()) << on_b.error_message();
  EXPECT_EQ(step1.step(), 1);
  const grpc::Status on_a = a.Act("shared", step1.next_state().blob(), &step2);
  ASSERT_TRUE(on_a.ok()) << on_a.error_message();
  EXPECT_EQ(step2.step(), 2);

  const std::string state = step1.next_state().blob();
  v1::ActResponse response;
  ExpectRefused(
      b.Act("shared", Forge(state, "shared", kInt64Max, 3e38f), &response),
      grpc::StatusCode::INVALID_ARGUMENT,
      "state.blob: signature does not verify: the episode state was edited, "
      "forged, corrupted or issued for another episode_id");
  ExpectRefused(b.Act("shared", Forge(state, "shared", kInt64Max, 3e38f, true),
                      &response),
                grpc::StatusCode::FAILED_PRECONDITION,
                "state.blob: episode state is not signed and this server "
                "accepts only signed states");
  ExpectRefused(b.Act("another-episode", state, &response),
                grpc::StatusCode::INVALID_ARGUMENT,
                "state.blob: signature does not verify");
}

TEST(EpisodeStateProcessTest, WorldReadableKeyFileStopsStartup) {
  const std::string key_file = WriteKeyFile();
  chmod(key_file.c_str(), 0644);
  const std::string stderr_path = TempPath("stderr");
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY, {"--state_key_file=" + key_file}, stderr_path);
  // Signal 0 sends nothing: this waits for the exit after the model loads.
  const int wait_status = server.SignalAndWait(0);
  ASSERT_NE(wait_status, -1);
  ASSERT_TRUE(WIFEXITED(wait_status));
  EXPECT_EQ(WEXITSTATUS(wait_status), 1);
  EXPECT_THAT(ReadFile(stderr_path),
              HasSubstr("state_key_file " + key_file +
                        ": every user may read it (mode 0644)"));
  std::remove(key_file.c_str());
  std::remove(stderr_path.c_str());
}

// Issue 28 item 7: a world-readable token file stops the start too (only
// the state-key file was checked), naming the flag and the file.
TEST(EpisodeStateProcessTest, WorldReadableTokenFileStopsStartup) {
  const std::string token_file = TempPath("tokens");
  std::ofstream(token_file) << std::string(64, 'c') << " client\n";
  chmod(token_file.c_str(), 0644);
  const std::string stderr_path = TempPath("stderr");
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY, {"--auth_token_file=" + token_file}, stderr_path);
  const int wait_status = server.SignalAndWait(0);
  ASSERT_NE(wait_status, -1);
  ASSERT_TRUE(WIFEXITED(wait_status));
  EXPECT_EQ(WEXITSTATUS(wait_status), 1);
  EXPECT_THAT(ReadFile(stderr_path),
              HasSubstr("auth_token_file " + token_file +
                        ": every user may read it (mode 0644), and it holds "
                        "bearer tokens"));
  std::remove(token_file.c_str());
  std::remove(stderr_path.c_str());
}

TEST(LogProcessTest, MebibyteEpisodeIdLogsOneBoundedLine) {
  Replica server({});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  const size_t log_bytes_before = server.Stderr().size();
  const std::string episode_id(1 << 20, 'a');
  v1::ActResponse response;
  const grpc::Status status = server.Act(episode_id, "", &response);
  EXPECT_EQ(status.error_message(),
            "episode_id: must be 1..128 bytes, got 1048576");
  // The error line is written as the call fails; wait for its end.
  const std::string line_end = "...[+1048448 bytes]\"";
  std::string log;
  for (int i = 0; i < 12000; ++i) {
    log = server.Stderr().substr(log_bytes_before);
    if (log.find(line_end) != std::string::npos &&
        log.find('\n', log.find(line_end)) != std::string::npos) {
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  EXPECT_LT(log.size(), 4096u);
  EXPECT_EQ(std::count(log.begin(), log.end(), '\n'), 1) << log;
  EXPECT_THAT(log, HasSubstr("gcvla_server: error Act episode=\"" +
                             std::string(128, 'a') + "...[+1048448 bytes]\""));
  EXPECT_THAT(log, HasSubstr("code=INVALID_ARGUMENT"));
}

// Issue 28 item 8 (c), the trigger through the binary: one tenant's stream
// of bad requests, well past the whole server's 20 error lines a second,
// each round followed by the first bad request of another tenant. Each
// tenant has its own budget (5 lines a second) inside the total, so every
// other tenant's first line is logged.
TEST(LogProcessTest, OneTenantsFloodDoesNotSilenceAnothersFirstErrorLine) {
  constexpr int kRounds = 5;
  constexpr int kFloodPerRound = 60;
  const std::string flood_token(40, 'f');
  auto quiet_token = [](int round) {
    return std::string(39, 'q') + std::to_string(round);
  };
  const std::string token_file = TempPath("tokens");
  {
    std::ofstream tokens(token_file);
    tokens << flood_token << " client\n";
    for (int round = 0; round < kRounds; ++round) {
      tokens << quiet_token(round) << " client\n";
    }
  }
  chmod(token_file.c_str(), 0600);
  const std::string stderr_path = TempPath("stderr");
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY, {"--auth_token_file=" + token_file}, stderr_path);
  ASSERT_TRUE(server.started());
  auto stub = v1::PolicyService::NewStub(grpc::CreateChannel(
      server.address(), grpc::InsecureChannelCredentials()));
  auto bad_act = [&](const std::string& token, const std::string& episode) {
    grpc::ClientContext context;
    context.AddMetadata("authorization", "Bearer " + token);
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(30));
    v1::ActRequest request;  // no observation: INVALID_ARGUMENT
    request.set_episode_id(episode);
    v1::ActResponse response;
    return stub->Act(&context, request, &response);
  };
  grpc::Status status;
  for (int i = 0; i < 300; ++i) {  // until it serves (~30 s hang guard)
    status = bad_act(flood_token, "warm-up");
    if (status.error_code() == grpc::StatusCode::INVALID_ARGUMENT) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT)
      << status.error_message();
  for (int round = 0; round < kRounds; ++round) {
    for (int i = 0; i < kFloodPerRound; ++i) {
      ASSERT_EQ(bad_act(flood_token, "flood").error_code(),
                grpc::StatusCode::INVALID_ARGUMENT);
    }
    ASSERT_EQ(bad_act(quiet_token(round), "quiet-" + std::to_string(round))
                  .error_code(),
              grpc::StatusCode::INVALID_ARGUMENT);
  }
  // Each line is written before its answer is sent.
  const std::string log = ReadFile(stderr_path);
  for (int round = 0; round < kRounds; ++round) {
    EXPECT_THAT(log, HasSubstr("episode=\"quiet-" + std::to_string(round) +
                               "\" step=-1 code=INVALID_ARGUMENT"))
        << "round " << round;
  }
  EXPECT_THAT(log, HasSubstr("(further errors of this client this second not "
                             "logged; gcvla_requests_total counts them)"));
  size_t flood_lines = 0;
  for (size_t at = log.find("episode=\"flood\""); at != std::string::npos;
       at = log.find("episode=\"flood\"", at + 1)) {
    ++flood_lines;
  }
  EXPECT_LT(flood_lines, size_t{kRounds * kFloodPerRound});
  std::remove(token_file.c_str());
  std::remove(stderr_path.c_str());
}

// Issue 28 item 8 (d): an over-long episode id is refused for the id before
// its state is verified (a state naming no loaded version would otherwise
// be checked against the serving version first and refused as forged);
// with a valid id the same state is verified and refused as forged, and a
// well-formed state of a model this server does not run is told so.
TEST(EpisodeStateProcessTest, OverLongEpisodeIdIsRefusedBeforeItsStateIsRead) {
  Replica server({});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  v1::ActResponse first;
  ASSERT_TRUE(server.Act("ep", "", &first).ok());
  std::string other_model = first.next_state().blob();
  other_model[14 + 7] ^= 1;  // a hex digit of the fingerprint ("sha256:...")
  v1::ActResponse response;
  ExpectRefused(server.Act("ep", other_model, &response),
                grpc::StatusCode::INVALID_ARGUMENT,
                "state.blob: checksum mismatch");
  const std::string long_id(129, 'e');
  const grpc::Status status = server.Act(long_id, other_model, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(status.error_message(),
            "episode_id: must be 1..128 bytes, got 129");
  // Re-tagged for "ep" (the sha256 anyone can compute): genuine in form,
  // from a model this server does not serve.
  std::string retagged = other_model.substr(0, other_model.size() - 32);
  std::string bound;
  PutLe(2, 4, &bound);
  retagged += Sha256(bound + "ep" + retagged);
  ExpectRefused(server.Act("ep", retagged, &response),
                grpc::StatusCode::FAILED_PRECONDITION,
                "which this server no longer serves");
}

int ConnectRaw(int port) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr = {};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(port);
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    close(fd);
    return -1;
  }
  timeval timeout = {10, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof(timeout));
  return fd;
}

bool SendAll(int fd, const std::string& bytes) {
  size_t sent = 0;
  while (sent < bytes.size()) {
    const ssize_t n =
        send(fd, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) return false;
    sent += n;
  }
  return true;
}

// One request on a fresh connection; the answer, read until the server
// closes; `closed` says whether it did.
std::string Exchange(int port, const std::string& request, bool* closed) {
  const int fd = ConnectRaw(port);
  if (fd < 0 || !SendAll(fd, request)) return "";
  std::string answer;
  char buffer[4096];
  for (;;) {
    const ssize_t n = recv(fd, buffer, sizeof(buffer), 0);
    if (n <= 0) {
      *closed = n == 0 || errno == ECONNRESET;
      break;
    }
    answer.append(buffer, n);
  }
  close(fd);
  return answer;
}

TEST(MetricsPortProcessTest, TwoHundredMegabytePostIsRefusedUnread) {
  Replica server({});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  const int port = server.metrics_port();
  const int64_t rss_before_kib = RssKib(server.process().pid());
  const std::string headers =
      "POST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: 209715200\r\n\r\n";
  bool closed = false;
  const std::string answer =
      Exchange(port, headers + std::string(64 << 10, 'x'), &closed);
  EXPECT_TRUE(closed);
  EXPECT_EQ(answer.rfind("HTTP/1.1 413 ", 0), 0u) << answer;
  EXPECT_THAT(answer, HasSubstr("request body refused: the metrics port takes "
                                "none (Content-Length 209715200 given)"));

  // The whole 200 MB: cut off once the loopback buffers are full.
  const int fd = ConnectRaw(port);
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd, headers));
  const std::string chunk(1 << 20, 'x');
  int64_t sent_bytes = 0;
  while (sent_bytes < (200 << 20) && SendAll(fd, chunk)) {
    sent_bytes += chunk.size();
  }
  close(fd);
  EXPECT_LT(sent_bytes, 64 << 20);
  EXPECT_LT(RssKib(server.process().pid()) - rss_before_kib, 16 << 10);

  closed = false;
  const std::string post = Exchange(
      port, "POST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\n\r\n",
      &closed);
  EXPECT_EQ(post.rfind("HTTP/1.1 405 ", 0), 0u) << post;
  EXPECT_THAT(post, HasSubstr("Allow: GET, HEAD"));
  EXPECT_THAT(post, HasSubstr("method POST not allowed"));
}

TEST(MetricsPortProcessTest, TwoSilentClientsDoNotDelayReadyz) {
  Replica server({});
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  const int silent_a = ConnectRaw(server.metrics_port());
  const int silent_b = ConnectRaw(server.metrics_port());
  ASSERT_GE(silent_a, 0);
  ASSERT_GE(silent_b, 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  const auto start = std::chrono::steady_clock::now();
  bool closed = false;
  const std::string ready =
      Exchange(server.metrics_port(), "GET /readyz HTTP/1.1\r\nHost: x\r\n\r\n",
               &closed);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
          .count();
  close(silent_a);
  close(silent_b);
  EXPECT_EQ(ready.rfind("HTTP/1.1 200 ", 0), 0u) << ready;
  EXPECT_LT(seconds, 1.0);
}

}  // namespace
}  // namespace gcvla

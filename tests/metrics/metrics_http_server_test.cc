// The HTTP side port on loopback: /metrics with the 0.0.4 content type,
// /healthz always 200, /readyz following its callback, 404 elsewhere; and
// the bounds a hostile client meets: only GET/HEAD, no request body (not
// even read), timeouts, and probes answered beside idle connections.
#include "metrics/metrics_http_server.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <httplib.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

namespace gcvla {
namespace metrics {
namespace {

MetricsHttpServer::Handlers ReadyHandlers() {
  return {[] { return std::string("x_total 1\n"); }, [] { return true; }};
}

// A raw loopback TCP connection, for requests httplib::Client would not
// send; recv gives up after `recv_timeout_s`.
int ConnectRaw(int port, int recv_timeout_s = 10) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr = {};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(port);
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    close(fd);
    return -1;
  }
  timeval timeout = {recv_timeout_s, 0};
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

// Everything until the peer closes (or resets, or the recv timeout).
// `closed` says whether it was the peer that ended it.
std::string ReadUntilClosed(int fd, bool* closed) {
  std::string bytes;
  char buffer[4096];
  for (;;) {
    const ssize_t n = recv(fd, buffer, sizeof(buffer), 0);
    if (n > 0) {
      bytes.append(buffer, n);
      continue;
    }
    *closed = n == 0 || errno == ECONNRESET;
    return bytes;
  }
}

int64_t ResidentKib() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  }
  return -1;
}

size_t Count(const std::string& text, const std::string& needle) {
  size_t count = 0;
  for (size_t at = text.find(needle); at != std::string::npos;
       at = text.find(needle, at + 1)) {
    ++count;
  }
  return count;
}

TEST(MetricsHttpServerTest, ServesMetricsHealthAndReadiness) {
  std::atomic<bool> ready{false};
  auto server = MetricsHttpServer::Start(
      "127.0.0.1:0", {[] { return std::string("x_total 1\n"); },
                      [&ready] { return ready.load(); }});
  ASSERT_TRUE(server.ok()) << server.status();
  ASSERT_GT((*server)->port(), 0);
  httplib::Client client("127.0.0.1", (*server)->port());

  auto metrics = client.Get("/metrics");
  ASSERT_TRUE(metrics);
  EXPECT_EQ(metrics->status, 200);
  EXPECT_EQ(metrics->body, "x_total 1\n");
  EXPECT_EQ(metrics->get_header_value("Content-Type"),
            "text/plain; version=0.0.4; charset=utf-8");

  EXPECT_EQ(client.Get("/healthz")->status, 200);
  EXPECT_EQ(client.Get("/readyz")->status, 503);
  ready = true;
  EXPECT_EQ(client.Get("/readyz")->status, 200);
  EXPECT_EQ(client.Get("/nothing")->status, 404);
}

TEST(MetricsHttpServerTest, MalformedAddressIsInvalidArgument) {
  auto server = MetricsHttpServer::Start("no-port", {});
  EXPECT_EQ(server.status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(MetricsHttpServerTest, BusyPortIsUnavailable) {
  auto first = MetricsHttpServer::Start(
      "127.0.0.1:0", {[] { return std::string(); }, [] { return true; }});
  ASSERT_TRUE(first.ok());
  auto second = MetricsHttpServer::Start(
      "127.0.0.1:" + std::to_string((*first)->port()),
      {[] { return std::string(); }, [] { return true; }});
  EXPECT_EQ(second.status().code(), absl::StatusCode::kUnavailable);
}

TEST(MetricsHttpServerTest, StopsRightAfterStart) {
  for (int i = 0; i < 20; ++i) {
    auto server = MetricsHttpServer::Start(
        "127.0.0.1:0", {[] { return std::string(); }, [] { return true; }});
    ASSERT_TRUE(server.ok());
  }  // each destructor returns: nothing left listening
}

TEST(MetricsHttpServerTest, HeadIsServedLikeGetWithoutBody) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  httplib::Client client("127.0.0.1", (*server)->port());
  auto head = client.Head("/readyz");
  ASSERT_TRUE(head);
  EXPECT_EQ(head->status, 200);
  EXPECT_EQ(head->body, "");
}

TEST(MetricsHttpServerTest, OtherMethodsAreRefused405WithAllow) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  httplib::Client client("127.0.0.1", (*server)->port());
  std::vector<httplib::Result> results;
  results.push_back(client.Post("/metrics"));
  results.push_back(client.Delete("/metrics"));
  results.push_back(client.Put("/readyz"));
  results.push_back(client.Options("/healthz"));
  for (const httplib::Result& result : results) {
    ASSERT_TRUE(result);
    EXPECT_EQ(result->status, 405);
    EXPECT_EQ(result->get_header_value("Allow"), "GET, HEAD");
    EXPECT_NE(result->body.find("not allowed: the metrics port serves only "
                                "GET and HEAD"),
              std::string::npos)
        << result->body;
  }
  EXPECT_EQ(client.Post("/metrics")->body,
            "method POST not allowed: the metrics port serves only GET and "
            "HEAD\n");
}

TEST(MetricsHttpServerTest, RequestWithBodyIsRefused413AndConnectionClosed) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  // The body looks like a second request: it must never be parsed as one.
  const int fd = ConnectRaw((*server)->port());
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd,
                      "GET /readyz HTTP/1.1\r\nHost: x\r\nContent-Length: "
                      "26\r\n\r\nGET /metrics HTTP/1.1\r\n\r\n"));
  bool closed = false;
  const std::string answer = ReadUntilClosed(fd, &closed);
  close(fd);
  EXPECT_TRUE(closed);
  EXPECT_EQ(answer.rfind("HTTP/1.1 413 ", 0), 0u) << answer;
  EXPECT_EQ(Count(answer, "HTTP/1.1"), 1u) << answer;
  EXPECT_NE(answer.find("request body refused: the metrics port takes none "
                        "(Content-Length 26 given)"),
            std::string::npos)
      << answer;
  EXPECT_NE(answer.find("Connection: close"), std::string::npos) << answer;
}

TEST(MetricsHttpServerTest, TwoHundredMegabytePostIsRefusedUnread) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  const int64_t rss_before_kib = ResidentKib();
  constexpr int64_t kBodyBytes = 200 << 20;  // 209715200
  // The answer to the headers and a little data.
  int fd = ConnectRaw((*server)->port());
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd,
                      "POST /metrics HTTP/1.1\r\nHost: x\r\n"
                      "Content-Length: 209715200\r\n\r\n" +
                          std::string(64 << 10, 'x')));
  bool closed = false;
  const std::string answer = ReadUntilClosed(fd, &closed);
  close(fd);
  EXPECT_TRUE(closed);
  EXPECT_EQ(answer.rfind("HTTP/1.1 413 ", 0), 0u) << answer;
  EXPECT_NE(answer.find("(Content-Length 209715200 given)"), std::string::npos)
      << answer;
  // The whole body: the server closes after its answer, so the sender is cut
  // off once the socket buffers (a few MiB on loopback) are full.
  fd = ConnectRaw((*server)->port());
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd,
                      "POST /metrics HTTP/1.1\r\nHost: x\r\n"
                      "Content-Length: 209715200\r\n\r\n"));
  const std::string chunk(1 << 20, 'x');
  int64_t sent_bytes = 0;
  while (sent_bytes < kBodyBytes && SendAll(fd, chunk)) {
    sent_bytes += chunk.size();
  }
  close(fd);
  EXPECT_LT(sent_bytes, 64 << 20);
  EXPECT_LT(ResidentKib() - rss_before_kib, 8 << 10)
      << "resident KiB before " << rss_before_kib;
}

TEST(MetricsHttpServerTest, TwoIdleConnectionsDoNotDelayReadyz) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  // Connected, sending nothing: each holds a pool thread until it times out.
  const int idle_a = ConnectRaw((*server)->port());
  const int idle_b = ConnectRaw((*server)->port());
  ASSERT_GE(idle_a, 0);
  ASSERT_GE(idle_b, 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  httplib::Client client("127.0.0.1", (*server)->port());
  client.set_read_timeout(3, 0);
  const auto start = std::chrono::steady_clock::now();
  auto ready = client.Get("/readyz");
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
          .count();
  close(idle_a);
  close(idle_b);
  ASSERT_TRUE(ready);
  EXPECT_EQ(ready->status, 200);
  EXPECT_LT(seconds, 1.0);
}

TEST(MetricsHttpServerTest, SlowRequestIsDroppedAfterReadTimeout) {
  MetricsHttpServer::Options options;
  options.idle_timeout_ms = 1000;
  options.read_timeout_ms = 300;
  auto server =
      MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers(), options);
  ASSERT_TRUE(server.ok()) << server.status();
  const int fd = ConnectRaw((*server)->port());
  ASSERT_GE(fd, 0);
  const auto start = std::chrono::steady_clock::now();
  ASSERT_TRUE(SendAll(fd, "GET /readyz HTTP/1.1\r\nHost: x\r\n"));
  bool closed = false;
  const std::string answer = ReadUntilClosed(fd, &closed);  // waits up to 10 s
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
          .count();
  close(fd);
  EXPECT_TRUE(closed);
  EXPECT_EQ(answer.find("200 OK"), std::string::npos) << answer;
  EXPECT_LT(seconds, 3.0);
}

TEST(MetricsHttpServerTest, OptionsOutOfRangeAreInvalidArgumentNamingThem) {
  MetricsHttpServer::Options options;
  options.num_threads = 0;
  auto server =
      MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers(), options);
  EXPECT_EQ(server.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(server.status().message(),
            "MetricsHttpServer::Options.num_threads=0 must be in [1, 256]");
  options = MetricsHttpServer::Options();
  options.read_timeout_ms = 0;
  server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers(), options);
  EXPECT_EQ(server.status().message(),
            "MetricsHttpServer::Options.read_timeout_ms=0 must be >= 1");
}

}  // namespace
}  // namespace metrics
}  // namespace gcvla

// The HTTP side port on loopback: /metrics with the 0.0.4 content type,
// /healthz always 200, /readyz following its callback, 404 elsewhere; and
// the bounds a hostile client meets: only GET/HEAD, no request body (not
// even read), a request's size and its time from the connection's start,
// connections per client, and probes answered beside stalled connections.
#include "metrics/metrics_http_server.h"

#include <gtest/gtest.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <string>
#include <thread>
#include <vector>

#include "tests/testing/raw_http.h"

namespace gcvla {
namespace metrics {
namespace {

using testing_util::ConnectRaw;
using testing_util::Exchange;
using testing_util::HttpAnswer;
using testing_util::HttpRequest;
using testing_util::ReadUntilClosed;
using testing_util::ResidentKib;
using testing_util::SendAll;

MetricsHttpServer::Handlers ReadyHandlers() {
  return {[] { return std::string("x_total 1\n"); }, [] { return true; }};
}

size_t Count(const std::string& text, const std::string& needle) {
  size_t count = 0;
  for (size_t at = text.find(needle); at != std::string::npos;
       at = text.find(needle, at + 1)) {
    ++count;
  }
  return count;
}

double SecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
      .count();
}

TEST(MetricsHttpServerTest, ServesMetricsHealthAndReadiness) {
  std::atomic<bool> ready{false};
  auto server = MetricsHttpServer::Start(
      "127.0.0.1:0", {[] { return std::string("x_total 1\n"); },
                      [&ready] { return ready.load(); }});
  ASSERT_TRUE(server.ok()) << server.status();
  const int port = (*server)->port();
  ASSERT_GT(port, 0);

  const HttpAnswer metrics = HttpRequest(port, "GET", "/metrics");
  EXPECT_EQ(metrics.status, 200);
  EXPECT_EQ(metrics.body, "x_total 1\n");
  EXPECT_EQ(metrics.Header("Content-Type"),
            "text/plain; version=0.0.4; charset=utf-8");
  EXPECT_EQ(metrics.Header("Connection"), "close");
  EXPECT_TRUE(metrics.closed);

  EXPECT_EQ(HttpRequest(port, "GET", "/healthz").status, 200);
  EXPECT_EQ(HttpRequest(port, "GET", "/readyz").status, 503);
  ready = true;
  EXPECT_EQ(HttpRequest(port, "GET", "/readyz").status, 200);
  EXPECT_EQ(HttpRequest(port, "GET", "/nothing").status, 404);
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

TEST(MetricsHttpServerTest, StopsRightAfterStartAndFreesItsPort) {
  int port = 0;
  for (int i = 0; i < 20; ++i) {
    auto server = MetricsHttpServer::Start(
        "127.0.0.1:" + std::to_string(port),
        {[] { return std::string(); }, [] { return true; }});
    ASSERT_TRUE(server.ok()) << "start " << i << ": " << server.status();
    port = (*server)->port();  // the next one binds the same port again
  }
}

TEST(MetricsHttpServerTest, HeadIsServedLikeGetWithoutBody) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  const HttpAnswer head = HttpRequest((*server)->port(), "HEAD", "/readyz");
  EXPECT_EQ(head.status, 200);
  EXPECT_EQ(head.body, "");
}

TEST(MetricsHttpServerTest, OtherMethodsAreRefused405WithAllow) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  for (const char* method : {"POST", "DELETE", "PUT", "OPTIONS"}) {
    const HttpAnswer answer =
        HttpRequest((*server)->port(), method, "/metrics");
    EXPECT_EQ(answer.status, 405) << method;
    EXPECT_EQ(answer.Header("Allow"), "GET, HEAD") << method;
    EXPECT_EQ(answer.body, std::string("method ") + method +
                               " not allowed: the metrics port serves only "
                               "GET and HEAD\n");
  }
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
  const std::string headers =
      "POST /metrics HTTP/1.1\r\nHost: x\r\n"
      "Content-Length: 209715200\r\n\r\n";
  // The answer to the headers and a little data.
  const HttpAnswer answer =
      Exchange((*server)->port(), headers + std::string(64 << 10, 'x'));
  EXPECT_TRUE(answer.closed);
  EXPECT_EQ(answer.status, 413) << answer.headers;
  EXPECT_NE(answer.body.find("(Content-Length 209715200 given)"),
            std::string::npos)
      << answer.body;
  // The whole body: the server closes after its answer, so the sender is cut
  // off once the socket buffers (a few MiB on loopback) are full.
  const int fd = ConnectRaw((*server)->port());
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd, headers));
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

TEST(MetricsHttpServerTest, RequestOverMaxRequestBytesIsRefusedAndCut) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  const int port = (*server)->port();
  // A request line one byte longer than the 16 KiB the whole request may
  // take, then nothing: refused from what has arrived, and closed.
  const std::string line = "GET /metrics?";
  const HttpAnswer long_line =
      Exchange(port, line + std::string((16 << 10) + 1 - line.size(), 'a'));
  EXPECT_EQ(long_line.status, 414) << long_line.headers;
  EXPECT_TRUE(long_line.closed);
  EXPECT_LT(long_line.seconds, 1.0);
  // Headers past 16 KiB in all, each of them short.
  std::string many = "GET /healthz HTTP/1.1\r\nHost: x\r\n";
  for (int i = 0; many.size() <= (16 << 10); ++i) {
    many +=
        "X-Filler-" + std::to_string(i) + ": " + std::string(100, 'b') + "\r\n";
  }
  const HttpAnswer long_headers = Exchange(port, many + "\r\n");
  EXPECT_EQ(long_headers.status, 431) << long_headers.headers;
  EXPECT_TRUE(long_headers.closed);
  // Well within the bound, 8 KiB of headers are served.
  std::string within = "GET /healthz HTTP/1.1\r\nHost: x\r\n";
  within += "X-Filler: " + std::string(8 << 10, 'c') + "\r\n\r\n";
  EXPECT_EQ(Exchange(port, within).status, 200);
}

TEST(MetricsHttpServerTest, TwoIdleConnectionsDoNotDelayReadyz) {
  auto server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers());
  ASSERT_TRUE(server.ok()) << server.status();
  // Connected, sending nothing.
  const int idle_a = ConnectRaw((*server)->port());
  const int idle_b = ConnectRaw((*server)->port());
  ASSERT_GE(idle_a, 0);
  ASSERT_GE(idle_b, 0);
  const HttpAnswer ready = HttpRequest((*server)->port(), "GET", "/readyz",
                                       /*recv_timeout_ms=*/3000);
  close(idle_a);
  close(idle_b);
  EXPECT_EQ(ready.status, 200);
  EXPECT_LT(ready.seconds, 1.0);
}

TEST(MetricsHttpServerTest, TricklingRequestIsCutAtReadTimeoutFromItsStart) {
  MetricsHttpServer::Options options;
  options.idle_timeout_ms = 1000;
  options.read_timeout_ms = 300;
  auto server =
      MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers(), options);
  ASSERT_TRUE(server.ok()) << server.status();
  const int fd = ConnectRaw((*server)->port());
  ASSERT_GE(fd, 0);
  const auto start = std::chrono::steady_clock::now();
  // One byte every 50 ms: never idle for long, never complete. Pacing the
  // bytes is the trigger; the send fails once the server has cut it.
  const std::string request = "GET /readyz HTTP/1.1\r\nHost: x\r\n";
  size_t sent = 0;
  while (sent < request.size() && SendAll(fd, request.substr(sent, 1))) {
    ++sent;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    char probe;
    const ssize_t n = recv(fd, &probe, 1, MSG_DONTWAIT | MSG_PEEK);
    if (n == 0 || (n < 0 && errno != EAGAIN)) break;  // closed by the server
  }
  const double seconds = SecondsSince(start);
  bool closed = false;
  const std::string answer = ReadUntilClosed(fd, &closed);
  close(fd);
  EXPECT_TRUE(closed);
  EXPECT_EQ(answer.find("200 OK"), std::string::npos) << answer;
  EXPECT_LT(sent, request.size());  // the request never completed
  EXPECT_GE(seconds, 0.25);
  EXPECT_LT(seconds, 1.0);  // 300 ms, not the 1 s idle timeout
}

TEST(MetricsHttpServerTest, ConnectionsBeyondThePerClientLimitAreClosedAtOnce) {
  MetricsHttpServer::Options options;
  options.max_connections_per_client = 3;
  auto server =
      MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers(), options);
  ASSERT_TRUE(server.ok()) << server.status();
  const int port = (*server)->port();
  // 127.0.0.2 holds its 3 connections open; its 4th and 5th are closed.
  std::vector<int> held;
  for (int i = 0; i < 5; ++i) {
    held.push_back(ConnectRaw(port, /*recv_timeout_ms=*/500, "127.0.0.2"));
    ASSERT_GE(held.back(), 0);
  }
  int closed_at_once = 0;
  for (int fd : held) {
    char byte;
    const ssize_t n = recv(fd, &byte, 1, 0);  // 0: closed; -1: held (timeout)
    closed_at_once += n == 0 || (n < 0 && errno == ECONNRESET);
  }
  EXPECT_EQ(closed_at_once, 2);
  // Another client is served beside them.
  const HttpAnswer probe = HttpRequest(port, "GET", "/healthz", 3000);
  EXPECT_EQ(probe.status, 200);
  EXPECT_LT(probe.seconds, 1.0);
  for (int fd : held) close(fd);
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
  options = MetricsHttpServer::Options();
  options.max_request_bytes = 100;
  server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers(), options);
  EXPECT_EQ(server.status().message(),
            "MetricsHttpServer::Options.max_request_bytes=100 must be in "
            "[4096, 1048576]");
  options = MetricsHttpServer::Options();
  options.max_connections_per_client = 300;
  server = MetricsHttpServer::Start("127.0.0.1:0", ReadyHandlers(), options);
  EXPECT_EQ(server.status().message(),
            "MetricsHttpServer::Options.max_connections_per_client=300 must "
            "be in [1, max_connections=256]");
}

}  // namespace
}  // namespace metrics
}  // namespace gcvla

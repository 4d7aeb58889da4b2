// The gcvla_server binary's side port against the two triggers of issue 28
// item 1, each while a /healthz probe runs beside it as the kubelet's would
// (every 100 ms, from 127.0.0.1): `GET /metrics?` followed by 64 MiB with no
// newline, and 16 sockets of another client (127.0.0.2) sending one byte
// every 3 s. Measured: the server's RSS from /proc, when each connection
// was cut, and every probe's answer and latency.
#include <gtest/gtest.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include "gmock/gmock.h"
#include "tests/testing/raw_http.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/server_process.h"

namespace gcvla {
namespace {

using testing_util::ConnectRaw;
using testing_util::HttpAnswer;
using testing_util::HttpRequest;
using testing_util::ResidentKib;
using testing_util::SendAll;
using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

class SidePortServer {
 public:
  SidePortServer() : process_(GCVLA_SERVER_BINARY, {}) {}

  void WaitServing() {
    ASSERT_TRUE(process_.started());
    auto stub = v1::PolicyService::NewStub(grpc::CreateChannel(
        process_.address(), grpc::InsecureChannelCredentials()));
    v1::ModelInfo info;
    const grpc::Status status = testing_util::AwaitModelInfo(*stub, &info);
    ASSERT_TRUE(status.ok()) << status.error_message();
  }
  int metrics_port() const {
    const std::string& address = process_.metrics_address();
    return std::stoi(address.substr(address.rfind(':') + 1));
  }
  int64_t rss_kib() const {
    return ResidentKib(std::to_string(process_.pid()));
  }

 private:
  testing_util::ServerProcess process_;
};

// GET /healthz every 100 ms (the pacing of a probe, not a wait) from
// 127.0.0.1 until Stop(), each with a 3 s recv timeout, sampling the
// server's RSS after each answer.
class HealthProbes {
 public:
  explicit HealthProbes(const SidePortServer& server)
      : thread_([this, &server] {
          while (!stop_) {
            const HttpAnswer answer =
                HttpRequest(server.metrics_port(), "GET", "/healthz", 3000);
            statuses_.push_back(answer.status);
            seconds_.push_back(answer.seconds);
            max_rss_kib_ = std::max<int64_t>(max_rss_kib_, server.rss_kib());
            ++done_;
            std::this_thread::sleep_for(std::chrono::milliseconds(100));
          }
        }) {}
  ~HealthProbes() { Stop(); }

  // Stops once at least `min_probes` have been answered or refused.
  void Stop(size_t min_probes = 0) {
    while (!stopped_ && probes_done() < min_probes) {
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    stop_ = true;
    if (thread_.joinable()) thread_.join();
    stopped_ = true;
  }
  size_t probes_done() const { return done_.load(); }
  const std::vector<int>& statuses() const { return statuses_; }
  double max_seconds() const {
    return seconds_.empty()
               ? 0
               : *std::max_element(seconds_.begin(), seconds_.end());
  }
  int64_t max_rss_kib() const { return max_rss_kib_; }

 private:
  std::atomic<bool> stop_{false};
  bool stopped_ = false;
  std::atomic<size_t> done_{0};
  std::vector<int> statuses_;  // written by thread_ until joined
  std::vector<double> seconds_;
  int64_t max_rss_kib_ = 0;
  std::thread thread_;  // last: starts after the members it writes
};

TEST(MetricsPortProcessTest, UnterminatedRequestLineIsCutAndRssStaysFlat) {
  SidePortServer server;
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  const int64_t rss_before_kib = server.rss_kib();
  HealthProbes probes(server);
  const int fd = ConnectRaw(server.metrics_port());
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd, "GET /metrics?"));
  const std::string chunk(1 << 20, 'a');
  int64_t sent_bytes = 0;
  while (sent_bytes < (64 << 20) && SendAll(fd, chunk)) {
    sent_bytes += chunk.size();
  }
  close(fd);
  const int64_t rss_after_kib = server.rss_kib();
  probes.Stop(/*min_probes=*/10);

  // Cut after the 16 KiB a request may take: what the sender got into the
  // socket is the loopback buffers, not 64 MiB.
  EXPECT_LT(sent_bytes, 64 << 20);
  EXPECT_LT(rss_after_kib - rss_before_kib, 4 << 10)
      << "RSS before " << rss_before_kib << " KiB";
  EXPECT_LT(probes.max_rss_kib() - rss_before_kib, 8 << 10);
  EXPECT_THAT(probes.statuses(), ::testing::Each(200));
  EXPECT_LT(probes.max_seconds(), 1.0);
  std::fprintf(stderr,
               "sent %lld bytes before the cut; RSS %lld KiB before, %lld "
               "after, %lld at most; %zu probes, slowest %.3f s\n",
               static_cast<long long>(sent_bytes),
               static_cast<long long>(rss_before_kib),
               static_cast<long long>(rss_after_kib),
               static_cast<long long>(probes.max_rss_kib()),
               probes.statuses().size(), probes.max_seconds());
}

// 16 connections from 127.0.0.2, each sending the next byte of a request
// every 3 s from its connect on; returns, per connection, the seconds from
// its first byte to the server's close (-1: still open after `limit_s`).
std::vector<double> TrickleUntilClosed(int port, int connections,
                                       double limit_s) {
  const std::string request = "GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n";
  std::vector<int> fds;
  for (int i = 0; i < connections; ++i) {
    fds.push_back(ConnectRaw(port, 1000, "127.0.0.2"));
  }
  const Clock::time_point start = Clock::now();
  std::vector<double> closed_after(connections, -1);
  size_t next_byte = 0;
  Clock::time_point next_send = start;
  int open = connections;
  while (open > 0 && SecondsSince(start) < limit_s) {
    if (Clock::now() >= next_send && next_byte < request.size()) {
      for (int i = 0; i < connections; ++i) {
        if (closed_after[i] < 0) SendAll(fds[i], request.substr(next_byte, 1));
      }
      ++next_byte;
      next_send += std::chrono::seconds(3);
    }
    std::vector<pollfd> polled;
    for (int i = 0; i < connections; ++i) {
      if (closed_after[i] < 0) polled.push_back({fds[i], POLLIN, 0});
    }
    poll(polled.data(), polled.size(), 50);
    for (int i = 0; i < connections; ++i) {
      char byte;
      if (closed_after[i] >= 0) continue;
      const ssize_t n = recv(fds[i], &byte, 1, MSG_DONTWAIT);
      if (n == 0 || (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK)) {
        closed_after[i] = SecondsSince(start);
        --open;
      }
    }
  }
  for (int fd : fds) close(fd);
  return closed_after;
}

TEST(MetricsPortProcessTest, SixteenTricklingSocketsAreCutAndProbesAnswer) {
  SidePortServer server;
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  HealthProbes probes(server);
  const std::vector<double> closed_after =
      TrickleUntilClosed(server.metrics_port(), 16, /*limit_s=*/20);
  probes.Stop(/*min_probes=*/10);

  // 8 per client are held (then cut 5 s after they began, though a byte
  // came every 3 s); the other 8 are closed at once.
  int refused = 0, cut = 0;
  for (double seconds : closed_after) {
    ASSERT_GE(seconds, 0) << "a trickling connection was never cut";
    if (seconds < 1.0) ++refused;
    if (seconds >= 4.5 && seconds < 7.0) ++cut;
  }
  EXPECT_EQ(refused, 8);
  EXPECT_EQ(cut, 8);
  EXPECT_GE(probes.statuses().size(), 30u);
  EXPECT_THAT(probes.statuses(), ::testing::Each(200));
  EXPECT_LT(probes.max_seconds(), 1.0);
  std::fprintf(stderr,
               "%d refused at once, %d cut; %zu probes, slowest %.3f s\n",
               refused, cut, probes.statuses().size(), probes.max_seconds());
}

}  // namespace
}  // namespace gcvla

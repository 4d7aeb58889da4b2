// The HTTP side port on loopback: /metrics with the 0.0.4 content type,
// /healthz always 200, /readyz following its callback, 404 elsewhere.
#include "metrics/metrics_http_server.h"

#include <gtest/gtest.h>
#include <httplib.h>

#include <atomic>

namespace gcvla {
namespace metrics {
namespace {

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

}  // namespace
}  // namespace metrics
}  // namespace gcvla

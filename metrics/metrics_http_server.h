// MetricsHttpServer: a process's HTTP side port (beside its RPC port). Serves
// GET and HEAD of /metrics (text exposition 0.0.4), /healthz (200 while the
// process lives) and /readyz (200 while `ready()` says so, else 503) on its
// own thread pool. Owns the listening socket and those threads.
// It is reachable by whoever reaches the port, so every request is bounded:
// any other method is refused 405 (with Allow), any request body 413
// before a byte of it is read, each connection carries one request and is
// closed after its answer, and reads and writes time out. A slow client
// holds one pool thread at most until its timeout; Options::num_threads
// of them are needed to delay a probe.
// Thread-safe: the handlers are called on the pool threads concurrently;
// the destructor stops and joins them.
#ifndef GCVLA_METRICS_METRICS_HTTP_SERVER_H_
#define GCVLA_METRICS_METRICS_HTTP_SERVER_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <thread>

#include "absl/status/statusor.h"

namespace httplib {
class Server;
}

namespace gcvla {
namespace metrics {

class MetricsHttpServer {
 public:
  struct Handlers {
    // The /metrics body.
    std::function<std::string()> metrics_text;
    // /readyz answers 200 when this returns true.
    std::function<bool()> ready;
  };

  struct Options {
    // Pool threads, one per connection being served; 1..256.
    int num_threads = 8;
    // Longest wait for a connection's request to begin, for each further
    // read of it, and for each write of the answer; at least 1.
    // idle_timeout_ms is rounded up to whole seconds (cpp-httplib).
    int64_t idle_timeout_ms = 5000;
    int64_t read_timeout_ms = 5000;
    int64_t write_timeout_ms = 5000;
  };

  // Listens on `address` ("host:port"; port 0 picks a free one).
  // INVALID_ARGUMENT for a malformed address or an option out of range
  // (naming it), UNAVAILABLE if it cannot bind.
  static absl::StatusOr<std::unique_ptr<MetricsHttpServer>> Start(
      const std::string& address, Handlers handlers, const Options& options);
  static absl::StatusOr<std::unique_ptr<MetricsHttpServer>> Start(
      const std::string& address, Handlers handlers);
  ~MetricsHttpServer();

  int port() const { return port_; }

 private:
  MetricsHttpServer();
  void InstallHandlers();

  Handlers handlers_;
  std::unique_ptr<httplib::Server> server_;
  std::thread listener_;
  std::atomic<bool> listener_stopped_{false};
  int port_ = 0;
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_METRICS_HTTP_SERVER_H_

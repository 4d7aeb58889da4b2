// MetricsHttpServer: a process's HTTP side port (beside its RPC port). Serves
// GET /metrics (text exposition 0.0.4), /healthz (200 while the process
// lives) and /readyz (200 while `ready()` says so, else 503) on its own
// thread pool of two threads. Owns the listening socket and those threads.
// Thread-safe: the handlers are called on the pool threads concurrently;
// the destructor stops and joins them.
#ifndef GCVLA_METRICS_METRICS_HTTP_SERVER_H_
#define GCVLA_METRICS_METRICS_HTTP_SERVER_H_

#include <atomic>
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

  // Listens on `address` ("host:port"; port 0 picks a free one).
  // INVALID_ARGUMENT for a malformed address, UNAVAILABLE if it cannot bind.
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

// MetricsHttpServer: a process's HTTP side port (beside its RPC port). Serves
// GET and HEAD of /metrics (text exposition 0.0.4), /healthz (200 while the
// process lives) and /readyz (200 while `ready()` says so, else 503) on GNU
// libmicrohttpd's event loop. Owns the listening socket, the daemon's
// threads and the thread that cuts connections past their deadline.
// It is reachable by whoever reaches the port, so every connection is
// bounded: its request (line plus headers) must fit in max_request_bytes
// (else 414/431 and closed) and arrive within read_timeout_ms of the
// connection's start, whatever it trickles; one request per connection,
// any other method 405 (with Allow), any request body 413 before a byte of
// it is read; at most max_connections_per_client connections per client
// address. A slow client holds no thread: probes are answered beside it.
// Thread-safe: the handlers are called on the daemon's threads
// concurrently; the destructor stops and joins every thread.
#ifndef GCVLA_METRICS_METRICS_HTTP_SERVER_H_
#define GCVLA_METRICS_METRICS_HTTP_SERVER_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "absl/status/statusor.h"

struct MHD_Daemon;

namespace gcvla {
namespace metrics {

// The handlers, options and connection deadlines the daemon's callbacks
// share (metrics_http_server.cc).
class HttpServerState;

class MetricsHttpServer {
 public:
  struct Handlers {
    // The /metrics body.
    std::function<std::string()> metrics_text;
    // /readyz answers 200 when this returns true.
    std::function<bool()> ready;
  };

  struct Options {
    // Event-loop threads (each serves many connections; a slow client holds
    // none); 1..256. Two let a scrape run beside a probe.
    int num_threads = 2;
    // A connection silent (no byte either way) for this long is closed;
    // libmicrohttpd counts whole seconds, so it is rounded up; >= 1.
    int64_t idle_timeout_ms = 5000;
    // The whole request (line plus headers) must have arrived this long
    // after the connection was accepted, however it is paced; >= 1.
    int64_t read_timeout_ms = 5000;
    // The answer must be written this long after its request arrived; >= 1.
    int64_t write_timeout_ms = 5000;
    // Most bytes of request line plus headers (libmicrohttpd's
    // per-connection memory pool); 4096..1 MiB.
    int64_t max_request_bytes = 16 << 10;
    // Connections at once, in all and from one client address; beyond
    // either a new connection is closed at once. 1..65536, the per-client
    // one at most max_connections.
    int max_connections = 256;
    int max_connections_per_client = 8;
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

  std::unique_ptr<HttpServerState> state_;
  MHD_Daemon* daemon_ = nullptr;
  int port_ = 0;
};

}  // namespace metrics
}  // namespace gcvla

#endif  // GCVLA_METRICS_METRICS_HTTP_SERVER_H_

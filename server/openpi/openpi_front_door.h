// OpenpiFrontDoor: openpi's websocket policy protocol served by gcvla_server
// itself (--openpi_listen). In-process rather than a gateway: no second hop
// (gRPC's p50 plus 0.3 ms at most, issue #31), and its observations enter
// PolicyService's one Act path (SubmitAct), so they batch with gRPC's in
// the same ServedVersion queues, under the same tenants, tokens, metrics
// and drain. Owns the listener, the Asio io_context and its threads (each
// connection an OpenpiSession on its own strand), the TLS context and the
// OpenpiContext the sessions share. Start() validates the options and the
// mapping against the default model; BeginDrain()/Stop() from any thread,
// after which nothing reaches the service. The schedulers must have
// stopped (every submitted observation answered) before it is destroyed.
#ifndef GCVLA_SERVER_OPENPI_OPENPI_FRONT_DOOR_H_
#define GCVLA_SERVER_OPENPI_OPENPI_FRONT_DOOR_H_

#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/ssl/context.hpp>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "server/openpi/openpi_context.h"
#include "server/server_credentials.h"

namespace gcvla::openpi {

class OpenpiFrontDoor {
 public:
  struct Options {
    // host:port; port 0 picks a free one (port()). Empty: no front door.
    std::string listen_address;
    // The mapping file (deploy/openpi/*.json); required.
    std::string mapping_file;
    // A larger message closes the connection with 1009.
    int64_t max_message_bytes = int64_t{16} << 20;
    // Open connections (websockets and handshakes); more get 503.
    int max_connections = 256;
    // Each observation's deadline (openpi clients send none).
    int64_t request_timeout_ms = 30000;
    // Asio threads: TLS, websocket framing, msgpack and mapping.
    int threads = 2;
    // TLS handshake plus the HTTP upgrade request, and a close handshake.
    int64_t handshake_timeout_ms = 10000;
    // A websocket waiting this long for its next message is closed with
    // 1001 (PolicyService::Options::stream_idle_timeout_ms). 0: never.
    int64_t idle_timeout_ms = 60000;
    // INVALID_ARGUMENT naming the field and quoting its value.
    absl::Status Validate() const;
  };
  // The server's parts; none owned, all outlive the front door.
  struct Parts {
    PolicyService* service = nullptr;
    const ModelManager* models = nullptr;
    ServerMetrics* metrics = nullptr;
    std::shared_ptr<const AuthTokens> auth_tokens;  // null: none needed
    TlsFiles tls;  // the server's: a certificate makes it wss
    std::function<bool()> serving;
  };

  // Binds and starts serving; fails naming the flag at fault
  // (--openpi_listen, --openpi_mapping, a TLS file).
  static absl::StatusOr<std::unique_ptr<OpenpiFrontDoor>> Start(
      const Options& options, const Parts& parts);
  ~OpenpiFrontDoor();

  int port() const { return port_; }
  // Stops accepting; idle websockets are closed with 1001 at once, busy
  // ones once their answer is written. Idempotent.
  void BeginDrain();
  // BeginDrain(), then waits until every connection has closed or
  // `deadline` passes, then stops the io threads. Idempotent.
  void Stop(absl::Time deadline);

 private:
  OpenpiFrontDoor() = default;
  absl::Status Listen(const std::string& address);
  absl::Status LoadTls(const TlsFiles& tls);
  void Accept();

  OpenpiContext context_;
  std::unique_ptr<boost::asio::ssl::context> tls_;  // null: plaintext
  // Last but the threads: destroying it destroys the sessions still queued.
  boost::asio::io_context io_;
  // Keeps the threads running while no connection is open.
  std::optional<
      boost::asio::executor_work_guard<boost::asio::io_context::executor_type>>
      work_;
  std::unique_ptr<boost::asio::ip::tcp::acceptor> acceptor_;
  int port_ = 0;
  std::vector<std::thread> threads_;
  std::atomic<bool> stopped_{false};
};

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_OPENPI_FRONT_DOOR_H_

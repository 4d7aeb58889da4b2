#include "metrics/metrics_http_server.h"

#include <httplib.h>
#include <sys/socket.h>

#include <cstdint>
#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "metrics/text_format.h"

namespace gcvla {
namespace metrics {
namespace {

struct HostPort {
  std::string host;
  int port = 0;
};

absl::StatusOr<HostPort> ParseAddress(const std::string& address) {
  const size_t colon = address.rfind(':');
  HostPort out;
  if (colon == std::string::npos || colon == 0 ||
      !absl::SimpleAtoi(address.substr(colon + 1), &out.port) || out.port < 0 ||
      out.port > 65535) {
    return absl::InvalidArgumentError(absl::StrCat(
        "metrics address must be host:port; got \"", address, "\""));
  }
  out.host = address.substr(0, colon);
  if (out.host.size() > 2 && out.host.front() == '[' &&
      out.host.back() == ']') {
    out.host = out.host.substr(1, out.host.size() - 2);  // [::1]
  }
  return out;
}

absl::Status ValidateOptions(const MetricsHttpServer::Options& options) {
  if (options.num_threads < 1 || options.num_threads > 256) {
    return absl::InvalidArgumentError(absl::StrCat(
        "MetricsHttpServer::Options.num_threads=", options.num_threads,
        " must be in [1, 256]"));
  }
  for (const auto& [name, value] :
       {std::pair<const char*, int64_t>{"idle_timeout_ms",
                                        options.idle_timeout_ms},
        {"read_timeout_ms", options.read_timeout_ms},
        {"write_timeout_ms", options.write_timeout_ms}}) {
    if (value < 1) {
      return absl::InvalidArgumentError(absl::StrCat(
          "MetricsHttpServer::Options.", name, "=", value, " must be >= 1"));
    }
  }
  return absl::OkStatus();
}

// Runs before cpp-httplib reads a body (it would read any length into
// memory): a request with a body is refused 413, then any method but GET
// and HEAD 405. The connection closes after the answer (one request per
// connection), so the unread body is never parsed.
httplib::Server::HandlerResponse RefuseUnlessBodilessGetOrHead(
    const httplib::Request& request, httplib::Response& response) {
  constexpr char kText[] = "text/plain; charset=utf-8";
  const std::string length = request.get_header_value("Content-Length");
  uint64_t length_bytes = 0;
  const bool has_length =
      request.has_header("Content-Length") &&
      !(absl::SimpleAtoi(length, &length_bytes) && length_bytes == 0);
  if (has_length || request.has_header("Transfer-Encoding")) {
    response.status = 413;
    response.set_content(
        absl::StrCat("request body refused: the metrics port takes none (",
                     has_length ? absl::StrCat("Content-Length ", length_bytes)
                                : "Transfer-Encoding",
                     " given); send GET or HEAD without a body\n"),
        kText);
    return httplib::Server::HandlerResponse::Handled;
  }
  if (request.method != "GET" && request.method != "HEAD") {
    response.status = 405;
    response.set_header("Allow", "GET, HEAD");
    response.set_content(absl::StrCat("method ", request.method,
                                      " not allowed: the metrics port "
                                      "serves only GET and HEAD\n"),
                         kText);
    return httplib::Server::HandlerResponse::Handled;
  }
  return httplib::Server::HandlerResponse::Unhandled;
}

// Whole seconds, rounded up (cpp-httplib's keep-alive timeout unit).
time_t CeilSeconds(int64_t ms) {
  return static_cast<time_t>((ms + 999) / 1000);
}

void ApplyLimits(const MetricsHttpServer::Options& options,
                 httplib::Server* server) {
  server->set_pre_routing_handler(RefuseUnlessBodilessGetOrHead);
  // The pre-routing handler refuses bodies first; this bounds what could
  // slip past it.
  server->set_payload_max_length(1024);
  server->set_keep_alive_max_count(1);
  server->set_keep_alive_timeout(CeilSeconds(options.idle_timeout_ms));
  server->set_read_timeout(options.read_timeout_ms / 1000,
                           (options.read_timeout_ms % 1000) * 1000);
  server->set_write_timeout(options.write_timeout_ms / 1000,
                            (options.write_timeout_ms % 1000) * 1000);
  const int threads = options.num_threads;
  server->new_task_queue = [threads] {
    return new httplib::ThreadPool(threads);
  };
}

}  // namespace

MetricsHttpServer::MetricsHttpServer()
    : server_(std::make_unique<httplib::Server>()) {}

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const std::string& address, Handlers handlers) {
  return Start(address, std::move(handlers), Options());
}

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const std::string& address, Handlers handlers, const Options& options) {
  if (absl::Status s = ValidateOptions(options); !s.ok()) return s;
  absl::StatusOr<HostPort> where = ParseAddress(address);
  if (!where.ok()) return where.status();
  std::unique_ptr<MetricsHttpServer> s(new MetricsHttpServer());
  s->handlers_ = std::move(handlers);
  s->InstallHandlers();
  ApplyLimits(options, s->server_.get());
  // httplib's default also sets SO_REUSEPORT, which would let a second server
  // share the port and answer half the scrapes: keep only SO_REUSEADDR.
  s->server_->set_socket_options([](int socket) {
    const int yes = 1;
    setsockopt(socket, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
  });
  s->port_ =
      where->port == 0
          ? s->server_->bind_to_any_port(where->host)
          : (s->server_->bind_to_port(where->host, where->port) ? where->port
                                                                : -1);
  if (s->port_ <= 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot listen for metrics on ", address));
  }
  httplib::Server* server = s->server_.get();
  std::atomic<bool>* stopped = &s->listener_stopped_;
  s->listener_ = std::thread([server, stopped] {
    server->listen_after_bind();
    *stopped = true;
  });
  return s;
}

MetricsHttpServer::~MetricsHttpServer() {
  // stop() does nothing until the accept loop has started, so a destructor
  // racing Start() repeats it until the loop has returned.
  while (listener_.joinable() && !listener_stopped_) {
    server_->stop();
    absl::SleepFor(absl::Milliseconds(1));
  }
  if (listener_.joinable()) listener_.join();
}

void MetricsHttpServer::InstallHandlers() {
  server_->Get(
      "/metrics", [this](const httplib::Request&, httplib::Response& response) {
        response.set_content(handlers_.metrics_text(), kTextContentType);
      });
  server_->Get("/healthz",
               [](const httplib::Request&, httplib::Response& response) {
                 response.set_content("ok\n", "text/plain; charset=utf-8");
               });
  server_->Get("/readyz",
               [this](const httplib::Request&, httplib::Response& response) {
                 const bool ready = handlers_.ready();
                 response.status = ready ? 200 : 503;
                 response.set_content(ready ? "ready\n" : "not ready\n",
                                      "text/plain; charset=utf-8");
               });
}

}  // namespace metrics
}  // namespace gcvla

#include "metrics/metrics_http_server.h"

#include <httplib.h>
#include <sys/socket.h>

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

}  // namespace

MetricsHttpServer::MetricsHttpServer()
    : server_(std::make_unique<httplib::Server>()) {}

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const std::string& address, Handlers handlers) {
  absl::StatusOr<HostPort> where = ParseAddress(address);
  if (!where.ok()) return where.status();
  std::unique_ptr<MetricsHttpServer> s(new MetricsHttpServer());
  s->handlers_ = std::move(handlers);
  s->InstallHandlers();
  // httplib's default also sets SO_REUSEPORT, which would let a second server
  // share the port and answer half the scrapes: keep only SO_REUSEADDR.
  s->server_->set_socket_options([](int socket) {
    const int yes = 1;
    setsockopt(socket, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
  });
  // Scrapes are rare and cheap: two threads, not one per core.
  s->server_->new_task_queue = [] { return new httplib::ThreadPool(2); };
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

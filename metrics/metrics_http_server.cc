#include "metrics/metrics_http_server.h"

#include <fcntl.h>
#include <microhttpd.h>
#include <netdb.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdint>
#include <cstring>
#include <map>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "metrics/text_format.h"

namespace gcvla {
namespace metrics {

// Every open connection's deadline, and the thread that cuts it there:
// libmicrohttpd's own timeout restarts at every byte, so a client sending
// one byte every few seconds would otherwise keep its connection for ever.
// A connection past its deadline is shut down (not closed: the daemon still
// owns the descriptor, and closes it after Remove(), so a shutdown never
// hits a reused descriptor). Thread-safe.
class ConnectionDeadlines {
 public:
  ConnectionDeadlines() : cutter_([this] { CutUntilStopped(); }) {}
  ~ConnectionDeadlines() {
    {
      absl::MutexLock lock(&mu_);
      stopped_ = true;
    }
    cutter_.join();
  }

  void Set(const void* connection, int fd, absl::Time deadline) {
    absl::MutexLock lock(&mu_);
    open_[connection] = {fd, deadline};
    changed_ = true;
  }
  // The connection's new deadline; nothing if it is not open.
  void Extend(const void* connection, absl::Time deadline) {
    absl::MutexLock lock(&mu_);
    auto it = open_.find(connection);
    if (it == open_.end()) return;
    it->second.deadline = deadline;
    changed_ = true;
  }
  // Called before the daemon closes the descriptor.
  void Remove(const void* connection) {
    absl::MutexLock lock(&mu_);
    open_.erase(connection);
  }

 private:
  struct Open {
    int fd;
    absl::Time deadline;
  };

  void CutUntilStopped() {
    absl::MutexLock lock(&mu_);
    while (!stopped_) {
      absl::Time next = absl::InfiniteFuture();
      const absl::Time now = absl::Now();
      for (auto& [connection, open] : open_) {
        if (open.deadline <= now) {
          shutdown(open.fd, SHUT_RDWR);  // the daemon then closes it
          open.deadline = absl::InfiniteFuture();
        }
        next = std::min(next, open.deadline);
      }
      changed_ = false;
      mu_.AwaitWithDeadline(
          absl::Condition(
              +[](ConnectionDeadlines* d) ABSL_EXCLUSIVE_LOCKS_REQUIRED(
                   d->mu_) { return d->changed_ || d->stopped_; },
              this),
          next);
    }
  }

  absl::Mutex mu_;
  std::map<const void*, Open> open_ ABSL_GUARDED_BY(mu_);
  bool changed_ ABSL_GUARDED_BY(mu_) = false;
  bool stopped_ ABSL_GUARDED_BY(mu_) = false;
  std::thread cutter_;  // last: starts after the members it reads
};

class HttpServerState {
 public:
  HttpServerState(MetricsHttpServer::Handlers handlers,
                  const MetricsHttpServer::Options& options)
      : handlers(std::move(handlers)), options(options) {}

  const MetricsHttpServer::Handlers handlers;
  const MetricsHttpServer::Options options;
  ConnectionDeadlines deadlines;
};

namespace {

constexpr char kPlainText[] = "text/plain; charset=utf-8";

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

absl::Status OutOfRange(absl::string_view name, int64_t value,
                        absl::string_view range) {
  return absl::InvalidArgumentError(absl::StrCat(
      "MetricsHttpServer::Options.", name, "=", value, " must be ", range));
}

absl::Status ValidateOptions(const MetricsHttpServer::Options& options) {
  if (options.num_threads < 1 || options.num_threads > 256) {
    return OutOfRange("num_threads", options.num_threads, "in [1, 256]");
  }
  for (const auto& [name, value] :
       {std::pair<const char*, int64_t>{"idle_timeout_ms",
                                        options.idle_timeout_ms},
        {"read_timeout_ms", options.read_timeout_ms},
        {"write_timeout_ms", options.write_timeout_ms}}) {
    if (value < 1) return OutOfRange(name, value, ">= 1");
  }
  if (options.max_request_bytes < 4096 ||
      options.max_request_bytes > (1 << 20)) {
    return OutOfRange("max_request_bytes", options.max_request_bytes,
                      "in [4096, 1048576]");
  }
  if (options.max_connections < options.num_threads ||
      options.max_connections > 65536) {
    return OutOfRange(
        "max_connections", options.max_connections,
        absl::StrCat("in [num_threads=", options.num_threads, ", 65536]"));
  }
  if (options.max_connections_per_client < 1 ||
      options.max_connections_per_client > options.max_connections) {
    return OutOfRange(
        "max_connections_per_client", options.max_connections_per_client,
        absl::StrCat("in [1, max_connections=", options.max_connections, "]"));
  }
  return absl::OkStatus();
}

// A bound, listening, non-blocking socket on host:port; -1 if none binds.
// SO_REUSEADDR only: SO_REUSEPORT would let a second server share the port
// and answer half the scrapes.
int Listen(const HostPort& where) {
  addrinfo hints = {};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
  addrinfo* found = nullptr;
  const std::string port = std::to_string(where.port);
  if (getaddrinfo(where.host.empty() ? nullptr : where.host.c_str(),
                  port.c_str(), &hints, &found) != 0) {
    return -1;
  }
  int fd = -1;
  for (addrinfo* a = found; a != nullptr && fd < 0; a = a->ai_next) {
    fd = socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC | SOCK_NONBLOCK,
                a->ai_protocol);
    if (fd < 0) continue;
    const int yes = 1;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
    if (bind(fd, a->ai_addr, a->ai_addrlen) != 0 || listen(fd, 128) != 0) {
      close(fd);
      fd = -1;
    }
  }
  freeaddrinfo(found);
  return fd;
}

int BoundPort(int fd) {
  sockaddr_storage addr = {};
  socklen_t len = sizeof(addr);
  if (getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) != 0) {
    return -1;
  }
  if (addr.ss_family == AF_INET6) {
    return ntohs(reinterpret_cast<sockaddr_in6*>(&addr)->sin6_port);
  }
  return ntohs(reinterpret_cast<sockaddr_in*>(&addr)->sin_port);
}

// Queues `body` with `status`; every answer closes its connection (one
// request per connection, so an unread body is never parsed as a request).
MHD_Result Answer(MHD_Connection* connection, unsigned int status,
                  const std::string& body, const char* content_type,
                  const char* allow = nullptr) {
  MHD_Response* response = MHD_create_response_from_buffer(
      body.size(), const_cast<char*>(body.data()), MHD_RESPMEM_MUST_COPY);
  if (response == nullptr) return MHD_NO;
  MHD_add_response_header(response, MHD_HTTP_HEADER_CONTENT_TYPE, content_type);
  MHD_add_response_header(response, MHD_HTTP_HEADER_CONNECTION, "close");
  if (allow != nullptr) {
    MHD_add_response_header(response, MHD_HTTP_HEADER_ALLOW, allow);
  }
  const MHD_Result queued = MHD_queue_response(connection, status, response);
  MHD_destroy_response(response);
  return queued;
}

// A request with a body is refused 413 before any of it is read, then any
// method but GET and HEAD 405. Empty when the request may be served.
MHD_Result RefuseUnlessBodilessGetOrHead(MHD_Connection* connection,
                                         const char* method, bool* refused) {
  *refused = true;
  const char* length = MHD_lookup_connection_value(
      connection, MHD_HEADER_KIND, MHD_HTTP_HEADER_CONTENT_LENGTH);
  const char* encoding = MHD_lookup_connection_value(
      connection, MHD_HEADER_KIND, MHD_HTTP_HEADER_TRANSFER_ENCODING);
  uint64_t length_bytes = 0;
  const bool has_length =
      length != nullptr &&
      !(absl::SimpleAtoi(length, &length_bytes) && length_bytes == 0);
  if (has_length || encoding != nullptr) {
    return Answer(
        connection, MHD_HTTP_CONTENT_TOO_LARGE,
        absl::StrCat("request body refused: the metrics port takes none (",
                     has_length ? absl::StrCat("Content-Length ", length_bytes)
                                : "Transfer-Encoding",
                     " given); send GET or HEAD without a body\n"),
        kPlainText);
  }
  if (std::strcmp(method, MHD_HTTP_METHOD_GET) != 0 &&
      std::strcmp(method, MHD_HTTP_METHOD_HEAD) != 0) {
    return Answer(connection, MHD_HTTP_METHOD_NOT_ALLOWED,
                  absl::StrCat("method ", method,
                               " not allowed: the metrics port serves only "
                               "GET and HEAD\n"),
                  kPlainText, "GET, HEAD");
  }
  *refused = false;
  return MHD_YES;
}

// Called once per request, when its line and headers have arrived: the
// answer is queued at once, so no body is ever read.
MHD_Result OnRequest(void* cls, MHD_Connection* connection, const char* url,
                     const char* method, const char* /*version*/,
                     const char* /*upload_data*/, size_t* /*upload_size*/,
                     void** /*request_state*/) {
  auto* state = static_cast<HttpServerState*>(cls);
  state->deadlines.Extend(
      connection,
      absl::Now() + absl::Milliseconds(state->options.write_timeout_ms));
  bool refused = false;
  const MHD_Result refusal =
      RefuseUnlessBodilessGetOrHead(connection, method, &refused);
  if (refused) return refusal;
  const std::string path = url;
  if (path == "/metrics") {
    return Answer(connection, MHD_HTTP_OK, state->handlers.metrics_text(),
                  kTextContentType);
  }
  if (path == "/healthz") {
    return Answer(connection, MHD_HTTP_OK, "ok\n", kPlainText);
  }
  if (path == "/readyz") {
    const bool ready = state->handlers.ready();
    return Answer(connection,
                  ready ? MHD_HTTP_OK : MHD_HTTP_SERVICE_UNAVAILABLE,
                  ready ? "ready\n" : "not ready\n", kPlainText);
  }
  return Answer(connection, MHD_HTTP_NOT_FOUND, "not found\n", kPlainText);
}

void OnConnection(void* cls, MHD_Connection* connection,
                  void** /*socket_context*/,
                  MHD_ConnectionNotificationCode code) {
  auto* state = static_cast<HttpServerState*>(cls);
  if (code == MHD_CONNECTION_NOTIFY_CLOSED) {
    state->deadlines.Remove(connection);
    return;
  }
  const MHD_ConnectionInfo* info =
      MHD_get_connection_info(connection, MHD_CONNECTION_INFO_CONNECTION_FD);
  if (info == nullptr) return;
  state->deadlines.Set(
      connection, info->connect_fd,
      absl::Now() + absl::Milliseconds(state->options.read_timeout_ms));
}

MHD_Daemon* StartDaemon(int listen_fd, HttpServerState* state) {
  const MetricsHttpServer::Options& o = state->options;
  const unsigned int idle_s =
      static_cast<unsigned int>((o.idle_timeout_ms + 999) / 1000);
  std::vector<MHD_OptionItem> options = {
      {MHD_OPTION_LISTEN_SOCKET, listen_fd, nullptr},
      {MHD_OPTION_CONNECTION_MEMORY_LIMIT,
       static_cast<intptr_t>(o.max_request_bytes), nullptr},
      {MHD_OPTION_CONNECTION_LIMIT, o.max_connections, nullptr},
      {MHD_OPTION_PER_IP_CONNECTION_LIMIT, o.max_connections_per_client,
       nullptr},
      {MHD_OPTION_CONNECTION_TIMEOUT, idle_s, nullptr},
      {MHD_OPTION_NOTIFY_CONNECTION, reinterpret_cast<intptr_t>(&OnConnection),
       state}};
  if (o.num_threads > 1) {
    options.push_back({MHD_OPTION_THREAD_POOL_SIZE, o.num_threads, nullptr});
  }
  options.push_back({MHD_OPTION_END, 0, nullptr});
  return MHD_start_daemon(MHD_USE_AUTO_INTERNAL_THREAD, 0, nullptr, nullptr,
                          &OnRequest, state, MHD_OPTION_ARRAY, options.data(),
                          MHD_OPTION_END);
}

}  // namespace

MetricsHttpServer::MetricsHttpServer() = default;

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const std::string& address, Handlers handlers) {
  return Start(address, std::move(handlers), Options());
}

absl::StatusOr<std::unique_ptr<MetricsHttpServer>> MetricsHttpServer::Start(
    const std::string& address, Handlers handlers, const Options& options) {
  if (absl::Status s = ValidateOptions(options); !s.ok()) return s;
  absl::StatusOr<HostPort> where = ParseAddress(address);
  if (!where.ok()) return where.status();
  const int listen_fd = Listen(*where);
  if (listen_fd < 0) {
    return absl::UnavailableError(absl::StrCat(
        "cannot listen for metrics on ", address, ": ", std::strerror(errno)));
  }
  std::unique_ptr<MetricsHttpServer> s(new MetricsHttpServer());
  s->state_ = std::make_unique<HttpServerState>(std::move(handlers), options);
  s->port_ = BoundPort(listen_fd);
  s->daemon_ = StartDaemon(listen_fd, s->state_.get());
  if (s->daemon_ == nullptr) {
    close(listen_fd);
    return absl::UnavailableError(absl::StrCat(
        "cannot serve metrics on ", address, ": libmicrohttpd did not start"));
  }
  return s;
}

MetricsHttpServer::~MetricsHttpServer() {
  // Joins the daemon's threads and closes every connection (and the
  // listening socket) before the state their callbacks read goes.
  if (daemon_ != nullptr) MHD_stop_daemon(daemon_);
}

}  // namespace metrics
}  // namespace gcvla

#include "server/openpi/openpi_front_door.h"

#include <boost/asio/strand.hpp>
#include <random>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/openpi/openpi_session.h"

namespace gcvla::openpi {

namespace net = boost::asio;
using tcp = boost::asio::ip::tcp;

namespace {

absl::Duration MsOrInfinite(int64_t ms) {
  return ms == 0 ? absl::InfiniteDuration() : absl::Milliseconds(ms);
}

std::string RandomHex16() {
  std::random_device device;
  const uint64_t bits = (uint64_t{device()} << 32) ^ device();
  return absl::StrFormat("%016x", bits);
}

}  // namespace

absl::Status OpenpiFrontDoor::Options::Validate() const {
  auto bad = [](absl::string_view flag, int64_t value, absl::string_view want) {
    return absl::InvalidArgumentError(
        absl::StrCat("--", flag, " must be ", want, ", got ", value));
  };
  if (mapping_file.empty()) {
    return absl::InvalidArgumentError(
        "--openpi_mapping is required with --openpi_listen (shipped: "
        "deploy/openpi/libero.json, deploy/openpi/aloha.json)");
  }
  if (max_message_bytes < 1024 || max_message_bytes > (int64_t{1} << 30)) {
    return bad("openpi_max_message_bytes", max_message_bytes, "1024..2^30");
  }
  if (max_connections < 1 || max_connections > 65536) {
    return bad("openpi_max_connections", max_connections, "1..65536");
  }
  if (request_timeout_ms < 1) {
    return bad("openpi_request_timeout_ms", request_timeout_ms, "at least 1");
  }
  if (threads < 1 || threads > 256) {
    return bad("openpi_threads", threads, "1..256");
  }
  if (handshake_timeout_ms < 1) {
    return bad("openpi handshake_timeout_ms", handshake_timeout_ms,
               "at least 1");
  }
  if (idle_timeout_ms < 0) {
    return bad("stream_idle_timeout_s (ms)", idle_timeout_ms, "at least 0");
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<OpenpiFrontDoor>> OpenpiFrontDoor::Start(
    const Options& options, const Parts& parts) {
  if (absl::Status valid = options.Validate(); !valid.ok()) return valid;
  absl::StatusOr<v1::ModelInfo> info = parts.models->Info(v1::ModelSpec());
  if (!info.ok()) return info.status();
  absl::StatusOr<OpenpiMapping> mapping =
      OpenpiMapping::Load(options.mapping_file);
  if (!mapping.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--openpi_mapping: ", mapping.status().message()));
  }
  ObservationDecoder::Options decoding;
  decoding.limits.max_bin_bytes = options.max_message_bytes;
  decoding.max_episode_id_bytes = parts.models->limits().max_episode_id_bytes;
  absl::StatusOr<ObservationDecoder> decoder =
      ObservationDecoder::Create(*std::move(mapping), *info, decoding);
  if (!decoder.ok()) {
    return absl::FailedPreconditionError(
        absl::StrCat("--openpi_mapping: ", decoder.status().message()));
  }
  std::unique_ptr<OpenpiFrontDoor> door(new OpenpiFrontDoor());
  OpenpiContext& c = door->context_;
  c.max_message_bytes = options.max_message_bytes;
  c.max_connections = options.max_connections;
  c.request_timeout = absl::Milliseconds(options.request_timeout_ms);
  c.handshake_timeout = absl::Milliseconds(options.handshake_timeout_ms);
  c.idle_timeout = MsOrInfinite(options.idle_timeout_ms);
  c.service = parts.service;
  c.models = parts.models;
  c.metrics = parts.metrics;
  c.auth_tokens = parts.auth_tokens;
  c.serving = parts.serving ? parts.serving : [] { return true; };
  c.decoder.emplace(*std::move(decoder));
  c.episode_prefix = absl::StrCat("openpi-", RandomHex16(), "-");
  if (absl::Status tls = door->LoadTls(parts.tls); !tls.ok()) return tls;
  if (absl::Status bound = door->Listen(options.listen_address); !bound.ok()) {
    return bound;
  }
  door->work_.emplace(net::make_work_guard(door->io_));
  door->Accept();
  for (int t = 0; t < options.threads; ++t) {
    door->threads_.emplace_back([io = &door->io_] { io->run(); });
  }
  return door;
}

absl::Status OpenpiFrontDoor::LoadTls(const TlsFiles& tls) {
  if (tls.tls_cert_file.empty()) return absl::OkStatus();
  try {
    tls_ = std::make_unique<net::ssl::context>(net::ssl::context::tls_server);
    tls_->set_options(
        net::ssl::context::default_workarounds | net::ssl::context::no_sslv2 |
        net::ssl::context::no_sslv3 | net::ssl::context::no_tlsv1 |
        net::ssl::context::no_tlsv1_1);
    tls_->use_certificate_chain_file(tls.tls_cert_file);
    tls_->use_private_key_file(tls.tls_key_file, net::ssl::context::pem);
    if (!tls.tls_client_ca_file.empty()) {
      tls_->load_verify_file(tls.tls_client_ca_file);
      tls_->set_verify_mode(net::ssl::verify_peer |
                            net::ssl::verify_fail_if_no_peer_cert);
    }
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(
        "openpi wss: --tls_cert_file/--tls_key_file/--tls_client_ca_file: ",
        e.what()));
  }
  return absl::OkStatus();
}

absl::Status OpenpiFrontDoor::Listen(const std::string& address) {
  const size_t colon = address.rfind(':');
  int port = -1;
  if (colon == std::string::npos ||
      !absl::SimpleAtoi(address.substr(colon + 1), &port) || port < 0 ||
      port > 65535) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--openpi_listen: expected HOST:PORT, got \"", address, "\""));
  }
  std::string host = address.substr(0, colon);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') {
    host = host.substr(1, host.size() - 2);
  }
  try {
    tcp::resolver resolver(io_);
    const tcp::endpoint endpoint =
        resolver.resolve(host, std::to_string(port))->endpoint();
    // On a strand: the accept handler and BeginDrain()'s close never race.
    acceptor_ = std::make_unique<tcp::acceptor>(net::make_strand(io_));
    acceptor_->open(endpoint.protocol());
    acceptor_->set_option(net::socket_base::reuse_address(true));
    acceptor_->bind(endpoint);
    acceptor_->listen(net::socket_base::max_listen_connections);
    port_ = acceptor_->local_endpoint().port();
  } catch (const std::exception& e) {
    return absl::UnavailableError(
        absl::StrCat("--openpi_listen ", address, ": ", e.what()));
  }
  return absl::OkStatus();
}

void OpenpiFrontDoor::Accept() {
  acceptor_->async_accept(
      net::make_strand(io_),
      [this](boost::beast::error_code ec, tcp::socket socket) {
        if (ec == net::error::operation_aborted || context_.draining) return;
        if (!ec) {
          const int open = context_.sessions.load();
          // Far over the limit: not even a 503 (a flood costs no more).
          if (open < 2 * context_.max_connections) {
            const bool over = open >= context_.max_connections;
            if (tls_ != nullptr) {
              std::make_shared<OpenpiSession<TlsStream>>(
                  &context_, std::move(socket), tls_.get(), over)
                  ->Start();
            } else {
              std::make_shared<OpenpiSession<PlainStream>>(
                  &context_, std::move(socket), nullptr, over)
                  ->Start();
            }
          }
        }
        Accept();
      });
}

void OpenpiFrontDoor::BeginDrain() {
  if (context_.draining.exchange(true)) return;
  if (acceptor_ == nullptr) return;  // Start() failed before listening
  net::post(acceptor_->get_executor(), [this] {
    boost::beast::error_code ignored;
    acceptor_->close(ignored);
  });
  absl::MutexLock lock(&context_.mu);
  for (const auto& [id, drain] : context_.drain_hooks) drain();
}

void OpenpiFrontDoor::Stop(absl::Time deadline) {
  BeginDrain();
  if (stopped_.exchange(true)) return;
  {
    absl::MutexLock lock(&context_.mu);
    while (context_.sessions.load() > 0 &&
           !context_.ended.WaitWithDeadline(&context_.mu, deadline)) {
    }
  }
  work_.reset();
  io_.stop();
  for (std::thread& t : threads_) t.join();
}

OpenpiFrontDoor::~OpenpiFrontDoor() { Stop(absl::Now()); }

}  // namespace gcvla::openpi

#include "server/openpi/openpi_session.h"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/beast/http.hpp>

#include "absl/strings/str_cat.h"
#include "server/log_text.h"
#include "server/openpi/openpi_answer.h"

namespace gcvla::openpi {

namespace beast = boost::beast;
namespace http = boost::beast::http;
namespace websocket = boost::beast::websocket;
namespace net = boost::asio;
using tcp = boost::asio::ip::tcp;

namespace {

template <class Stream>
websocket::stream<Stream> MakeWebsocket(tcp::socket socket,
                                        net::ssl::context* tls) {
  if constexpr (std::is_same_v<Stream, TlsStream>) {
    return websocket::stream<Stream>(std::move(socket), *tls);
  } else {
    return websocket::stream<Stream>(std::move(socket));
  }
}

// Text frames must be UTF-8: bytes that are not are replaced, and the
// text is cut to a bound.
std::string AsFrameText(absl::string_view text) {
  std::string out;
  for (size_t i = 0; i < text.size() && out.size() < 4096;) {
    const unsigned char c = text[i];
    const int n = c < 0x80         ? 1
                  : (c >> 5) == 6  ? 2
                  : (c >> 4) == 14 ? 3
                  : (c >> 3) == 30 ? 4
                                   : 0;
    bool ok = n > 0 && i + n <= text.size();
    for (int k = 1; ok && k < n; ++k) ok = (text[i + k] & 0xC0) == 0x80;
    if (ok) {
      out.append(text.data() + i, n);
      i += n;
    } else {
      out.push_back('?');
      ++i;
    }
  }
  return out;
}

void CountConnection(OpenpiContext* context, OpenpiConnectionOutcome outcome) {
  context->metrics->openpi_connections_total[static_cast<int>(outcome)]
      ->Increment();
}

}  // namespace

template <class Stream>
OpenpiSession<Stream>::OpenpiSession(OpenpiContext* context, tcp::socket socket,
                                     net::ssl::context* tls, bool over_limit)
    : context_(context),
      ws_(MakeWebsocket<Stream>(std::move(socket), tls)),
      idle_(ws_.get_executor()),
      over_limit_(over_limit) {
  context_->sessions.fetch_add(1);
}

template <class Stream>
OpenpiSession<Stream>::~OpenpiSession() {
  if (upgraded_) context_->metrics->openpi_connections.Decrement();
  absl::MutexLock lock(&context_->mu);
  context_->drain_hooks.erase(id_);
  context_->sessions.fetch_sub(1);
  context_->ended.SignalAll();
}

template <class Stream>
void OpenpiSession<Stream>::Start() {
  net::dispatch(ws_.get_executor(),
                [self = this->shared_from_this()] { self->Begin(); });
}

template <class Stream>
void OpenpiSession<Stream>::Begin() {
  {
    absl::MutexLock lock(&context_->mu);
    id_ = context_->next_session_id++;
    context_->drain_hooks[id_] = [weak = this->weak_from_this(),
                                  executor = ws_.get_executor()] {
      net::post(executor, [weak] {
        if (auto self = weak.lock()) self->BeginDrain();
      });
    };
  }
  beast::get_lowest_layer(ws_).expires_after(
      absl::ToChronoMilliseconds(context_->handshake_timeout));
  if constexpr (kTls) {
    ws_.next_layer().async_handshake(
        net::ssl::stream_base::server,
        [self = this->shared_from_this()](beast::error_code ec) {
          if (ec) {
            CountConnection(self->context_,
                            OpenpiConnectionOutcome::kBadRequest);
            return;
          }
          self->ReadRequest();
        });
  } else {
    ReadRequest();
  }
}

template <class Stream>
void OpenpiSession<Stream>::ReadRequest() {
  parser_.emplace();
  parser_->header_limit(16 << 10);
  parser_->body_limit(4 << 10);
  http::async_read(
      ws_.next_layer(), buffer_, *parser_,
      [self = this->shared_from_this()](beast::error_code ec, std::size_t) {
        self->OnRequest(ec);
      });
}

template <class Stream>
void OpenpiSession<Stream>::OnRequest(beast::error_code ec) {
  if (ec) {  // a probe that only connected is not counted
    if (ec != http::error::end_of_stream) {
      CountConnection(context_, OpenpiConnectionOutcome::kBadRequest);
    }
    return;
  }
  request_ = parser_->release();
  parser_.reset();
  const unsigned version = request_.version();
  if (!websocket::is_upgrade(request_)) {
    HttpResponse answer = PlainHttpAnswer(request_, context_->serving());
    if (request_.target() != "/healthz") {
      CountConnection(context_, OpenpiConnectionOutcome::kBadRequest);
    }
    Answer(std::move(answer));
    return;
  }
  if (over_limit_) {
    CountConnection(context_, OpenpiConnectionOutcome::kOverLimit);
    Answer(TextResponse(
        http::status::service_unavailable, version,
        absl::StrCat("RESOURCE_EXHAUSTED: ", context_->max_connections,
                     " connections are open (--openpi_max_connections); "
                     "retry later")));
    return;
  }
  if (context_->draining) {
    Answer(TextResponse(http::status::service_unavailable, version,
                        "UNAVAILABLE: server is draining; retry on another "
                        "replica"));
    return;
  }
  const auto header = request_.find(http::field::authorization);
  std::optional<absl::string_view> authorization;
  if (header != request_.end()) {
    authorization =
        absl::string_view(header->value().data(), header->value().size());
  }
  absl::StatusOr<Caller> caller =
      AuthenticateUpgrade(context_->auth_tokens.get(), authorization);
  if (!caller.ok()) {
    const bool denied =
        caller.status().code() == absl::StatusCode::kPermissionDenied;
    CountConnection(context_, denied
                                  ? OpenpiConnectionOutcome::kForbidden
                                  : OpenpiConnectionOutcome::kUnauthenticated);
    HttpResponse refused = TextResponse(
        denied ? http::status::forbidden : http::status::unauthorized, version,
        absl::StrCat(denied ? "PERMISSION_DENIED: " : "UNAUTHENTICATED: ",
                     caller.status().message()));
    if (!denied) refused.set(http::field::www_authenticate, "Api-Key");
    Answer(std::move(refused));
    return;
  }
  caller_ = *std::move(caller);
  log_key_ = context_->auth_tokens != nullptr
                 ? absl::StrCat("tenant:", caller_.tenant)
                 : PeerKey();
  Upgrade();
}

template <class Stream>
void OpenpiSession<Stream>::Answer(HttpResponse response) {
  answer_ = std::make_shared<HttpResponse>(std::move(response));
  http::async_write(
      ws_.next_layer(), *answer_,
      [self = this->shared_from_this()](beast::error_code, std::size_t) {
        beast::error_code ignored;
        beast::get_lowest_layer(self->ws_).socket().shutdown(
            tcp::socket::shutdown_send, ignored);
      });
}

template <class Stream>
void OpenpiSession<Stream>::Upgrade() {
  beast::get_lowest_layer(ws_).expires_never();
  websocket::stream_base::timeout timeout;
  timeout.handshake_timeout =
      absl::ToChronoMilliseconds(context_->handshake_timeout);
  timeout.idle_timeout = websocket::stream_base::none();
  timeout.keep_alive_pings = false;
  ws_.set_option(timeout);
  ws_.set_option(
      websocket::stream_base::decorator([](websocket::response_type& r) {
        r.set(http::field::server, "gcvla-serve");
      }));
  ws_.read_message_max(0);  // the session bounds messages itself (1009)
  ws_.auto_fragment(false);
  ws_.async_accept(request_,
                   [self = this->shared_from_this()](beast::error_code ec) {
                     self->OnUpgraded(ec);
                   });
}

template <class Stream>
void OpenpiSession<Stream>::OnUpgraded(beast::error_code ec) {
  if (ec) {
    CountConnection(context_, OpenpiConnectionOutcome::kBadRequest);
    return;
  }
  upgraded_ = true;
  CountConnection(context_, OpenpiConnectionOutcome::kAccepted);
  context_->metrics->openpi_connections.Increment();
  request_ = {};
  const absl::StatusOr<v1::ModelInfo> info =
      context_->models->Info(v1::ModelSpec());
  if (!info.ok()) {
    Close(websocket::close_code::try_again_later,
          "no model is serving new episodes");
    return;
  }
  action_dims_ = context_->decoder->mapping().ActionDims(*info);
  episode_id_ = context_->NewEpisodeId();
  Write(EncodeMetadata(*info, action_dims_, context_->decoder->mapping().name(),
                       episode_id_),
        /*binary=*/true);
}

template <class Stream>
void OpenpiSession<Stream>::Write(std::string bytes, bool binary) {
  out_ = std::move(bytes);
  ws_.binary(binary);
  ws_.async_write(net::buffer(out_), [self = this->shared_from_this()](
                                         beast::error_code ec, std::size_t) {
    if (!ec) self->ReadNext();
  });
}

template <class Stream>
void OpenpiSession<Stream>::ReadNext() {
  if (draining_ || context_->draining) {
    Close(websocket::close_code::going_away, "server is draining");
    return;
  }
  buffer_.clear();
  reading_ = true;
  ArmIdle();
  ReadSome();
}

template <class Stream>
void OpenpiSession<Stream>::ReadSome() {
  const std::size_t room =
      static_cast<std::size_t>(context_->max_message_bytes) + 1 -
      buffer_.size();
  ws_.async_read_some(buffer_, std::min<std::size_t>(room, 1 << 16),
                      [self = this->shared_from_this()](beast::error_code ec,
                                                        std::size_t bytes) {
                        self->OnReadSome(ec, bytes);
                      });
}

template <class Stream>
void OpenpiSession<Stream>::OnReadSome(beast::error_code ec, std::size_t) {
  if (ec) {  // the client closed, or our close (idle, drain) went through
    reading_ = false;
    idle_.cancel();
    return;
  }
  if (buffer_.size() > static_cast<std::size_t>(context_->max_message_bytes)) {
    reading_ = false;
    Close(websocket::close_code::too_big,
          absl::StrCat("message over ", context_->max_message_bytes,
                       " bytes (--openpi_max_message_bytes)"));
    return;
  }
  if (!ws_.is_message_done()) {
    ReadSome();
    return;
  }
  reading_ = false;
  idle_.cancel();
  OnMessage();
}

template <class Stream>
absl::Status OpenpiSession<Stream>::ChooseEpisode(
    const OpenpiObservation& observation, std::string* id, bool* fresh) {
  *fresh = observation.reset || !episode_has_steps_;
  if (observation.reset) {
    *id = observation.episode_id.has_value() ? *observation.episode_id
                                             : context_->NewEpisodeId();
    return absl::OkStatus();
  }
  *id = episode_id_;
  if (!observation.episode_id.has_value()) return absl::OkStatus();
  if (!*fresh) {
    return absl::InvalidArgumentError(absl::StrCat(
        "episode_id: honoured only on an episode's first observation (a new "
        "connection, or one with \"reset\": true); episode \"",
        ForLog(episode_id_, kMaxLoggedIdBytes), "\" has begun"));
  }
  *id = *observation.episode_id;
  return absl::OkStatus();
}

template <class Stream>
void OpenpiSession<Stream>::OnMessage() {
  const absl::Time start = absl::Now();
  if (!ws_.got_binary()) {
    SendError(absl::InvalidArgumentError(
                  "observation: expected a binary msgpack frame, got text"),
              start, /*record=*/true);
    return;
  }
  const auto bytes = buffer_.cdata();
  absl::StatusOr<OpenpiObservation> observation = context_->decoder->Decode(
      absl::string_view(static_cast<const char*>(bytes.data()), bytes.size()));
  std::string id;
  bool fresh = false;
  absl::Status chosen = observation.status();
  if (chosen.ok()) chosen = ChooseEpisode(*observation, &id, &fresh);
  if (!chosen.ok()) {
    SendError(chosen, start, /*record=*/true);
    return;
  }
  request_proto_.Clear();
  request_proto_.set_episode_id(id);
  *request_proto_.mutable_observation() = std::move(observation->observation);
  if (!fresh) request_proto_.mutable_state()->set_blob(state_blob_);
  buffer_.clear();
  response_.Clear();
  PolicyService::ActCall call;
  call.deadline = start + context_->request_timeout;
  call.tenant = caller_.tenant;
  call.log_key = log_key_;
  context_->service->SubmitAct(
      std::move(call), request_proto_, &response_,
      [self = this->shared_from_this(), executor = ws_.get_executor(),
       start](const absl::Status& status) {
        net::post(executor,
                  [self, status, start] { self->OnActDone(status, start); });
      });
}

template <class Stream>
void OpenpiSession<Stream>::OnActDone(const absl::Status& status,
                                      absl::Time start) {
  if (!status.ok()) {
    const std::string message =
        status.code() == absl::StatusCode::kInvalidArgument
            ? context_->decoder->NameKeyIn(status.message())
            : std::string(status.message());
    SendError(absl::Status(status.code(), message), start, /*record=*/false);
    return;
  }
  absl::StatusOr<std::string> answer = EncodeAnswer(response_, action_dims_);
  if (!answer.ok()) {
    SendError(answer.status(), start, /*record=*/false);
    return;
  }
  episode_id_ = request_proto_.episode_id();
  state_blob_ = response_.next_state().blob();
  episode_has_steps_ = true;
  Write(*std::move(answer), /*binary=*/true);
}

template <class Stream>
void OpenpiSession<Stream>::SendError(const absl::Status& status,
                                      absl::Time start, bool record) {
  if (record) {
    context_->service->RecordTransportAnswer(Rpc::kOpenpi, episode_id_, start,
                                             log_key_, status);
  }
  Write(AsFrameText(absl::StrCat(GrpcCodeName(static_cast<int>(status.code())),
                                 ": ", status.message())),
        /*binary=*/false);
}

template <class Stream>
void OpenpiSession<Stream>::Close(websocket::close_code code,
                                  std::string reason) {
  if (closing_) return;
  closing_ = true;
  idle_.cancel();
  if (reason.size() > 120) reason.resize(120);
  ws_.async_close(websocket::close_reason(code, reason),
                  [self = this->shared_from_this()](beast::error_code) {});
}

template <class Stream>
void OpenpiSession<Stream>::BeginDrain() {
  draining_ = true;
  if (!upgraded_) {  // a handshake still going: it ends here
    beast::get_lowest_layer(ws_).cancel();
    return;
  }
  if (reading_) {
    Close(websocket::close_code::going_away, "server is draining");
  }
}

template <class Stream>
void OpenpiSession<Stream>::ArmIdle() {
  if (context_->idle_timeout == absl::InfiniteDuration()) return;
  idle_.expires_after(absl::ToChronoMilliseconds(context_->idle_timeout));
  idle_.async_wait([self = this->shared_from_this()](beast::error_code ec) {
    if (ec || !self->reading_) return;
    self->Close(websocket::close_code::going_away,
                absl::StrCat("idle timeout: no message for ",
                             absl::FormatDuration(self->context_->idle_timeout),
                             " (--stream_idle_timeout_s)"));
  });
}

template <class Stream>
std::string OpenpiSession<Stream>::PeerKey() const {
  beast::error_code ec;
  const tcp::endpoint peer =
      beast::get_lowest_layer(ws_).socket().remote_endpoint(ec);
  return ec ? "ip:unknown" : absl::StrCat("ip:", peer.address().to_string());
}

template class OpenpiSession<PlainStream>;
template class OpenpiSession<TlsStream>;

}  // namespace gcvla::openpi

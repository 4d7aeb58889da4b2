// OpenpiSession: one connection to the openpi port, on its own strand: the
// TLS handshake (wss), the HTTP request (plain answers, or the websocket
// upgrade after authentication), the metadata, then one observation at a
// time: read a whole message, map it, hand it to PolicyService::SubmitAct,
// write the answer (or an error text frame), and only then read the next
// (so a connection has at most one observation in flight). Holds the
// episode: its id, and the signed EpisodeState of its last answer. Every
// member is touched on the strand only; model workers post back to it.
// Owned by the shared_ptrs of its pending operations.
#ifndef GCVLA_SERVER_OPENPI_OPENPI_SESSION_H_
#define GCVLA_SERVER_OPENPI_OPENPI_SESSION_H_

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "gcvla/v1/policy.pb.h"
#include "server/openpi/openpi_context.h"
#include "server/openpi/openpi_http.h"

namespace gcvla::openpi {

using PlainStream = boost::beast::tcp_stream;
using TlsStream = boost::beast::ssl_stream<boost::beast::tcp_stream>;

template <class Stream>
class OpenpiSession
    : public std::enable_shared_from_this<OpenpiSession<Stream>> {
 public:
  // `socket` is accepted on its own strand; `tls` set iff Stream is TLS.
  OpenpiSession(OpenpiContext* context, boost::asio::ip::tcp::socket socket,
                boost::asio::ssl::context* tls, bool over_limit);
  ~OpenpiSession();
  // Goes on on the session's strand (the caller's thread is the
  // acceptor's).
  void Start();

 private:
  using Self = OpenpiSession<Stream>;
  static constexpr bool kTls = std::is_same_v<Stream, TlsStream>;

  // Registers the drain hook, then the TLS handshake or the HTTP request.
  void Begin();
  void ReadRequest();
  void OnRequest(boost::beast::error_code ec);
  void Answer(HttpResponse response);
  void Upgrade();
  void OnUpgraded(boost::beast::error_code ec);
  void ReadNext();
  void ReadSome();
  void OnReadSome(boost::beast::error_code ec, std::size_t bytes);
  void OnMessage();
  void OnActDone(const absl::Status& status, absl::Time start);
  // An error text frame "<CODE>: <message>"; `record`: count the answer
  // (one PolicyService did not answer).
  void SendError(const absl::Status& status, absl::Time start, bool record);
  // The episode this observation runs in, per "reset" and "episode_id";
  // INVALID_ARGUMENT for an "episode_id" on a later step.
  absl::Status ChooseEpisode(const OpenpiObservation& observation,
                             std::string* id, bool* fresh);
  void Write(std::string bytes, bool binary);
  void Close(boost::beast::websocket::close_code code, std::string reason);
  void BeginDrain();
  void ArmIdle();
  // The socket's peer, "ip:<address>", for error-log budgets.
  std::string PeerKey() const;

  OpenpiContext* const context_;
  boost::beast::websocket::stream<Stream> ws_;
  boost::asio::steady_timer idle_;
  const bool over_limit_;
  int64_t id_ = -1;  // in context_->drain_hooks
  boost::beast::flat_buffer buffer_;
  std::optional<
      boost::beast::http::request_parser<boost::beast::http::string_body>>
      parser_;
  HttpRequest request_;
  std::shared_ptr<HttpResponse> answer_;  // the HTTP answer being written
  std::string out_;                       // the frame being written
  Caller caller_;
  std::string log_key_;
  bool upgraded_ = false;
  bool reading_ = false;  // a read waits for the next message
  bool closing_ = false;
  bool draining_ = false;
  // The episode: id, whether a step has been answered, its last state.
  std::string episode_id_;
  bool episode_has_steps_ = false;
  std::string state_blob_;
  std::vector<uint32_t> action_dims_;
  std::string mapping_name_;
  // The observation in flight (at most one).
  v1::ActRequest request_proto_;
  v1::ActResponse response_;
};

extern template class OpenpiSession<PlainStream>;
extern template class OpenpiSession<TlsStream>;

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_OPENPI_SESSION_H_

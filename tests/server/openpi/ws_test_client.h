// WsClient: a blocking Boost.Beast websocket client for the openpi front
// door's tests (one per connection, on the test's thread), UpgradeStatus()
// for the HTTP status of an upgrade the server declines, and Answer, one
// decoded msgpack message held with its bytes. Test-only.
#ifndef GCVLA_TESTS_SERVER_OPENPI_WS_TEST_CLIENT_H_
#define GCVLA_TESTS_SERVER_OPENPI_WS_TEST_CLIENT_H_

#include <gtest/gtest.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <string>
#include <utility>

#include "server/openpi/msgpack_reader.h"
#include "server/openpi/ndarray.h"

namespace gcvla::openpi::testing {

namespace beast = boost::beast;
namespace http = boost::beast::http;
namespace websocket = boost::beast::websocket;
namespace net = boost::asio;
using tcp = boost::asio::ip::tcp;

// A blocking websocket client of the test thread.
class WsClient {
 public:
  // The upgrade's HTTP answer is kept (response()); connected() says
  // whether it was 101.
  explicit WsClient(int port, const std::string& authorization = "")
      : ws_(io_) {
    tcp::resolver resolver(io_);
    net::connect(ws_.next_layer(),
                 resolver.resolve("127.0.0.1", std::to_string(port)));
    ws_.set_option(websocket::stream_base::decorator(
        [authorization](websocket::request_type& r) {
          if (!authorization.empty()) {
            r.set(http::field::authorization, authorization);
          }
        }));
    beast::error_code ec;
    ws_.handshake(response_, "127.0.0.1", "/", ec);
    connected_ = !ec;
  }
  bool connected() const { return connected_; }

  void Send(const std::string& bytes) {
    ws_.binary(true);
    ws_.write(net::buffer(bytes));
  }
  void SendText(const std::string& text) {
    ws_.text(true);
    ws_.write(net::buffer(text));
  }
  // The next message; `binary` says which kind it was. Empty with ec set
  // when the server closed.
  std::string Receive(bool* binary = nullptr, beast::error_code* ec = nullptr) {
    beast::flat_buffer buffer;
    beast::error_code local;
    ws_.read(buffer, ec != nullptr ? *ec : local);
    if (binary != nullptr) *binary = ws_.got_binary();
    return beast::buffers_to_string(buffer.data());
  }
  websocket::close_reason reason() const { return ws_.reason(); }

 private:
  net::io_context io_;
  websocket::stream<tcp::socket> ws_;
  websocket::response_type response_;
  bool connected_ = false;
};

// The HTTP status a websocket upgrade request gets (Beast's client keeps
// no response of a declined upgrade).
inline http::status UpgradeStatus(int port, const std::string& authorization) {
  net::io_context io;
  beast::tcp_stream stream(io);
  tcp::resolver resolver(io);
  stream.connect(resolver.resolve("127.0.0.1", std::to_string(port)));
  http::request<http::empty_body> request(http::verb::get, "/", 11);
  request.set(http::field::host, "127.0.0.1");
  request.set(http::field::connection, "Upgrade");
  request.set(http::field::upgrade, "websocket");
  request.set(http::field::sec_websocket_version, "13");
  request.set(http::field::sec_websocket_key, "dGhlIHNhbXBsZSBub25jZQ==");
  if (!authorization.empty()) {
    request.set(http::field::authorization, authorization);
  }
  http::write(stream, request);
  beast::flat_buffer buffer;
  http::response<http::string_body> response;
  http::read(stream, buffer, response);
  return response.result();
}

// One decoded binary answer, held with its bytes.
struct Answer {
  std::string bytes;
  msgpack::object_handle handle;
  const msgpack::object& root() const { return handle.get(); }
  const msgpack::object* at(const char* key) const {
    return FindKey(root(), key);
  }
  std::string str(const char* key) const {
    return std::string(BytesOf(*at(key)).value_or(""));
  }
  NdArrayView actions() const {
    return *ReadNdArray(*at("actions"), "actions", {DType::kF4});
  }
};

inline Answer Decode(std::string bytes) {
  Answer a;
  a.bytes = std::move(bytes);
  absl::StatusOr<msgpack::object_handle> h = ReadMsgpack(a.bytes, {});
  EXPECT_TRUE(h.ok()) << h.status();
  if (h.ok()) a.handle = *std::move(h);
  return a;
}

}  // namespace gcvla::openpi::testing

#endif  // GCVLA_TESTS_SERVER_OPENPI_WS_TEST_CLIENT_H_

// Raw HTTP/1.1 over loopback TCP, for tests of the side port: requests a
// client library would not send (a request line without end, one byte
// every few seconds, a body on a GET), from a chosen loopback source
// address (127.0.0.2 is another client than 127.0.0.1), and the answer
// parsed into status, headers and body. Stateless; any thread.
#ifndef GCVLA_TESTS_TESTING_RAW_HTTP_H_
#define GCVLA_TESTS_TESTING_RAW_HTTP_H_

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <fstream>
#include <string>

namespace gcvla::testing_util {

// A connected socket to 127.0.0.1:port from `source_ip` (any port), whose
// recv gives up after `recv_timeout_ms`; -1 on failure.
inline int ConnectRaw(int port, int recv_timeout_ms = 10000,
                      const char* source_ip = nullptr) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (source_ip != nullptr) {
    sockaddr_in source = {};
    source.sin_family = AF_INET;
    inet_pton(AF_INET, source_ip, &source.sin_addr);
    if (bind(fd, reinterpret_cast<sockaddr*>(&source), sizeof(source)) != 0) {
      close(fd);
      return -1;
    }
  }
  sockaddr_in addr = {};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(port);
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    close(fd);
    return -1;
  }
  timeval timeout = {recv_timeout_ms / 1000, (recv_timeout_ms % 1000) * 1000};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof(timeout));
  return fd;
}

inline bool SendAll(int fd, const std::string& bytes) {
  size_t sent = 0;
  while (sent < bytes.size()) {
    const ssize_t n =
        send(fd, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) return false;
    sent += n;
  }
  return true;
}

// Everything until the peer closes (or resets, or the recv timeout).
// `closed` says whether it was the peer that ended it.
inline std::string ReadUntilClosed(int fd, bool* closed) {
  std::string bytes;
  char buffer[4096];
  for (;;) {
    const ssize_t n = recv(fd, buffer, sizeof(buffer), 0);
    if (n > 0) {
      bytes.append(buffer, n);
      continue;
    }
    *closed = n == 0 || errno == ECONNRESET;
    return bytes;
  }
}

struct HttpAnswer {
  int status = -1;      // -1: no answer
  std::string headers;  // the status line and header lines, CRLF-separated
  std::string body;
  double seconds = 0;  // from connect to the close
  bool closed = false;

  // The value of header `name` (exact case), empty if absent.
  std::string Header(const std::string& name) const {
    const size_t at = headers.find("\r\n" + name + ": ");
    if (at == std::string::npos) return "";
    const size_t begin = at + name.size() + 4;
    return headers.substr(begin, headers.find("\r\n", begin) - begin);
  }
};

inline HttpAnswer ParseAnswer(const std::string& raw) {
  HttpAnswer answer;
  const size_t end = raw.find("\r\n\r\n");
  if (raw.rfind("HTTP/1.", 0) != 0 || end == std::string::npos) return answer;
  answer.status = std::atoi(raw.c_str() + 9);
  answer.headers = raw.substr(0, end);
  answer.body = raw.substr(end + 4);
  return answer;
}

// One request on a fresh connection, its answer read until the close.
inline HttpAnswer Exchange(int port, const std::string& request,
                           int recv_timeout_ms = 10000,
                           const char* source_ip = nullptr) {
  const auto start = std::chrono::steady_clock::now();
  const int fd = ConnectRaw(port, recv_timeout_ms, source_ip);
  if (fd < 0) return {};
  bool closed = false;
  std::string raw;
  if (SendAll(fd, request)) raw = ReadUntilClosed(fd, &closed);
  close(fd);
  HttpAnswer answer = ParseAnswer(raw);
  answer.closed = closed;
  answer.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
          .count();
  return answer;
}

// `method path` with a Host header and nothing else.
inline HttpAnswer HttpRequest(int port, const std::string& method,
                              const std::string& path,
                              int recv_timeout_ms = 10000) {
  return Exchange(port, method + " " + path + " HTTP/1.1\r\nHost: x\r\n\r\n",
                  recv_timeout_ms);
}

// VmRSS of `pid` ("self" for this process) in KiB; -1 if unreadable.
inline int64_t ResidentKib(const std::string& pid = "self") {
  std::ifstream status("/proc/" + pid + "/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  }
  return -1;
}

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_RAW_HTTP_H_

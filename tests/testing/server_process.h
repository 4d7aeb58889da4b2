// ServerProcess: a gcvla_server child process on loopback ports the kernel
// picks, for tests that need the real binary. The child's stdout goes to
// /dev/null and its stderr to a file (a leftover descriptor would hold
// ctest's pipe open), and the destructor kills and reaps it whatever
// assertion failed. Not thread-safe; one owner.
#ifndef GCVLA_TESTS_TESTING_SERVER_PROCESS_H_
#define GCVLA_TESTS_TESTING_SERVER_PROCESS_H_

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

namespace gcvla::testing_util {

// A free loopback port: bind to 0, read it back, release it.
inline int FreeLoopbackPort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr = {};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr));
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  close(fd);
  return ntohs(addr.sin_port);
}

class ServerProcess {
 public:
  // Starts `binary --listen 127.0.0.1:0 --metrics_address=127.0.0.1:0
  // extra_args...`: the server binds ports the kernel picks (tests run in
  // parallel, and a port found free and bound later can be taken
  // meanwhile), and address() reads them from its "listening on" and
  // "metrics on" lines once it says SERVING (warmed up: /readyz is 200).
  // Its stderr goes to `stderr_path` if given (the test reads it), else to
  // a file of its own removed with it.
  ServerProcess(const std::string& binary,
                const std::vector<std::string>& extra_args,
                const std::string& stderr_path = "")
      : stderr_path_(stderr_path.empty() ? OwnLogPath() : stderr_path),
        own_log_(stderr_path.empty()) {
    std::vector<std::string> args = {binary, "--listen", "127.0.0.1:0",
                                     "--metrics_address=127.0.0.1:0"};
    args.insert(args.end(), extra_args.begin(), extra_args.end());
    const int log_fd =
        open(stderr_path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
    pid_ = fork();
    if (pid_ == 0) {
      const int null_fd = open("/dev/null", O_WRONLY);
      dup2(null_fd, STDOUT_FILENO);
      dup2(log_fd < 0 ? null_fd : log_fd, STDERR_FILENO);
      std::vector<char*> argv;
      for (std::string& arg : args) argv.push_back(arg.data());
      argv.push_back(nullptr);
      execv(binary.c_str(), argv.data());
      _exit(127);
    }
    if (log_fd >= 0) close(log_fd);
  }
  ~ServerProcess() {
    if (pid_ > 0 && kill(pid_, SIGKILL) == 0) waitpid(pid_, nullptr, 0);
    if (own_log_) unlink(stderr_path_.c_str());
  }
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  bool started() const { return pid_ > 0; }
  pid_t pid() const { return pid_; }
  // "127.0.0.1:<port>" once the server is SERVING: waits for its log lines
  // (up to two minutes, or until it exits); empty if it never served.
  const std::string& address() const {
    AwaitPorts();
    return address_;
  }
  const std::string& metrics_address() const {
    AwaitPorts();
    return metrics_address_;
  }
  // "127.0.0.1:<port>" of the openpi websocket front door (--openpi_listen)
  // once the server is SERVING; empty when its log names none.
  const std::string& openpi_address() const {
    AwaitPorts();
    return openpi_address_;
  }

  // Sends `signal_number`, waits for the exit, and returns the wait status
  // (-1 if it could not be reaped). The destructor then has nothing to do.
  int SignalAndWait(int signal_number) {
    if (pid_ <= 0 || kill(pid_, signal_number) != 0) return -1;
    int status = 0;
    const bool reaped = waitpid(pid_, &status, 0) == pid_;
    pid_ = -1;
    return reaped ? status : -1;
  }

 private:
  static std::string OwnLogPath() {
    char path[] = "/tmp/gcvla_server_process_XXXXXX";
    const int fd = mkstemp(path);
    if (fd >= 0) close(fd);
    return path;
  }

  // The port the server's log gives after `prefix` ("... (port N)"), or 0.
  static int PortAfter(const std::string& log, const std::string& prefix) {
    const size_t at = log.find(prefix);
    if (at == std::string::npos) return 0;
    const size_t port = log.find("(port ", at);
    const size_t line_end = log.find('\n', at);
    if (port == std::string::npos || port > line_end) return 0;
    return std::atoi(log.c_str() + port + 6);
  }

  // Whether the child has not exited (asked without reaping it, so that
  // SignalAndWait and the destructor still can).
  bool Running() const {
    siginfo_t info = {};
    return waitid(P_PID, pid_, &info, WEXITED | WNOHANG | WNOWAIT) == 0 &&
           info.si_pid == 0;
  }

  void AwaitPorts() const {
    if (!address_.empty() || pid_ <= 0) return;
    const auto give_up =
        std::chrono::steady_clock::now() + std::chrono::seconds(120);
    while (std::chrono::steady_clock::now() < give_up && Running()) {
      std::ifstream in(stderr_path_);
      const std::string log((std::istreambuf_iterator<char>(in)),
                            std::istreambuf_iterator<char>());
      const int port = PortAfter(log, "gcvla_server: listening on ");
      const int metrics = PortAfter(log, "gcvla_server: metrics on ");
      const bool serving = log.find("gcvla_server: warm-up done, SERVING\n") !=
                           std::string::npos;
      if (port > 0 && metrics > 0 && serving) {
        address_ = "127.0.0.1:" + std::to_string(port);
        metrics_address_ = "127.0.0.1:" + std::to_string(metrics);
        const int openpi =
            PortAfter(log, "gcvla_server: openpi websocket listening on ");
        if (openpi > 0) openpi_address_ = "127.0.0.1:" + std::to_string(openpi);
        return;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  }

  const std::string stderr_path_;
  const bool own_log_;
  mutable std::string address_;
  mutable std::string metrics_address_;
  mutable std::string openpi_address_;
  pid_t pid_ = -1;
};

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_SERVER_PROCESS_H_

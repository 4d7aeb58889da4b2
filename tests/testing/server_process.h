// ServerProcess: a gcvla_server child process on free loopback ports, for
// tests that need the real binary. The child's output goes to /dev/null (a
// leftover descriptor would hold ctest's pipe open) or its stderr to a file
// the test names, and the destructor
// kills and reaps it whatever assertion failed. Not thread-safe; one owner.
#ifndef GCVLA_TESTS_TESTING_SERVER_PROCESS_H_
#define GCVLA_TESTS_TESTING_SERVER_PROCESS_H_

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <string>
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
  // Starts `binary --listen <free port> --metrics_address=<free port>
  // extra_args...` (its own metrics port: tests run in parallel). With
  // `stderr_path`, the child's stderr goes to that file (truncated).
  ServerProcess(const std::string& binary,
                const std::vector<std::string>& extra_args,
                const std::string& stderr_path = "")
      : address_("127.0.0.1:" + std::to_string(FreeLoopbackPort())),
        metrics_address_("127.0.0.1:" + std::to_string(FreeLoopbackPort())) {
    std::vector<std::string> args = {binary, "--listen", address_,
                                     "--metrics_address=" + metrics_address_};
    args.insert(args.end(), extra_args.begin(), extra_args.end());
    pid_ = fork();
    if (pid_ == 0) {
      const int null_fd = open("/dev/null", O_WRONLY);
      dup2(null_fd, STDOUT_FILENO);
      dup2(null_fd, STDERR_FILENO);
      if (!stderr_path.empty()) {
        dup2(open(stderr_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600),
             STDERR_FILENO);
      }
      std::vector<char*> argv;
      for (std::string& arg : args) argv.push_back(arg.data());
      argv.push_back(nullptr);
      execv(binary.c_str(), argv.data());
      _exit(127);
    }
  }
  ~ServerProcess() {
    if (pid_ > 0 && kill(pid_, SIGKILL) == 0) waitpid(pid_, nullptr, 0);
  }
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  bool started() const { return pid_ > 0; }
  pid_t pid() const { return pid_; }
  const std::string& address() const { return address_; }
  const std::string& metrics_address() const { return metrics_address_; }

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
  const std::string address_;
  const std::string metrics_address_;
  pid_t pid_ = -1;
};

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_SERVER_PROCESS_H_

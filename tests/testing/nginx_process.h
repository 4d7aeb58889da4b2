// NginxProcess: nginx in front of gcvla_server replicas for the C++
// failover tests, from deploy/nginx/gcvla-grpc.conf made fit for a test by
// tests/testing/nginx_test_config.py (the script the Python tests use). One
// foreground process on a free loopback port, in a scratch directory;
// killed and reaped by the destructor. Without nginx (deploy/install-deps.sh
// installs nginx-light) error() says so and the test fails. Not
// thread-safe; one owner.
#ifndef GCVLA_TESTS_TESTING_NGINX_PROCESS_H_
#define GCVLA_TESTS_TESTING_NGINX_PROCESS_H_

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <string>
#include <thread>
#include <vector>

#include "tests/testing/server_process.h"

namespace gcvla::testing_util {

class NginxProcess {
 public:
  // `source_dir`: the repository root; `directory`: created, holds the
  // config, logs and temp files; `upstreams`: host:port of each replica.
  NginxProcess(const std::string& source_dir, const std::string& directory,
               const std::vector<std::string>& upstreams)
      : port_(FreeLoopbackPort()) {
    const std::string nginx = FindNginx();
    if (nginx.empty()) {
      error_ =
          "nginx not found on PATH or in /usr/sbin: run "
          "deploy/install-deps.sh (it installs nginx-light)";
      return;
    }
    std::string command = "mkdir -p '" + directory + "' && /usr/bin/python3 '" +
                          source_dir + "/tests/testing/nginx_test_config.py' " +
                          std::to_string(port_) + " '" + directory + "'";
    for (const std::string& upstream : upstreams) command += " " + upstream;
    const std::string conf = directory + "/nginx.conf";
    command += " > '" + conf + "'";
    if (std::system(command.c_str()) != 0) {
      error_ = "could not write " + conf + " with nginx_test_config.py";
      return;
    }
    pid_ = fork();
    if (pid_ == 0) {
      const int log = open((directory + "/stderr.log").c_str(),
                           O_WRONLY | O_CREAT | O_TRUNC, 0600);
      dup2(log, STDOUT_FILENO);
      dup2(log, STDERR_FILENO);
      const std::string prefix = directory + "/";
      const std::string error_log = directory + "/startup.error.log";
      execl(nginx.c_str(), nginx.c_str(), "-p", prefix.c_str(), "-c",
            conf.c_str(), "-e", error_log.c_str(), "-g",
            "daemon off; master_process off;", static_cast<char*>(nullptr));
      _exit(127);
    }
    if (!AwaitListening()) error_ = "nginx is not listening; see " + directory;
  }
  ~NginxProcess() {
    if (pid_ > 0 && kill(pid_, SIGKILL) == 0) waitpid(pid_, nullptr, 0);
  }
  NginxProcess(const NginxProcess&) = delete;
  NginxProcess& operator=(const NginxProcess&) = delete;

  // Empty when nginx is up.
  const std::string& error() const { return error_; }
  std::string address() const { return "127.0.0.1:" + std::to_string(port_); }

 private:
  static std::string FindNginx() {
    for (const char* path : {"/usr/sbin/nginx", "/usr/bin/nginx"}) {
      if (access(path, X_OK) == 0) return path;
    }
    return "";
  }

  bool AwaitListening() {
    for (int i = 0; i < 600; ++i) {  // 30 s
      if (waitpid(pid_, nullptr, WNOHANG) == pid_) {
        pid_ = -1;
        return false;
      }
      const int fd = socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in addr = {};
      addr.sin_family = AF_INET;
      addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      addr.sin_port = htons(port_);
      const bool up =
          connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0;
      close(fd);
      if (up) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return false;
  }

  const int port_;
  pid_t pid_ = -1;
  std::string error_;
};

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_NGINX_PROCESS_H_

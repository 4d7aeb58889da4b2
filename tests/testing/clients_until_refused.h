// ClientsUntilRefused: N client threads that each call the server back to
// back until a call fails, for the drain and SIGTERM tests that count every
// answer against what the server says it ran.
#ifndef GCVLA_TESTS_TESTING_CLIENTS_UNTIL_REFUSED_H_
#define GCVLA_TESTS_TESTING_CLIENTS_UNTIL_REFUSED_H_

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <functional>
#include <thread>
#include <vector>

namespace gcvla::testing_util {

class ClientsUntilRefused {
 public:
  // call(client, step) makes client's step-th call (step = how many it has
  // had answered OK so far) and returns its status; the first non-OK one
  // ends that client.
  using Call = std::function<grpc::Status(int client, int step)>;

  ClientsUntilRefused(int clients, Call call)
      : call_(std::move(call)), ok_(clients), last_(clients) {
    for (std::atomic<int>& n : ok_) n = 0;
    for (int c = 0; c < clients; ++c) {
      threads_.emplace_back([this, c] {
        while ((last_[c] = call_(c, ok_[c])).ok()) ++ok_[c];
      });
    }
  }
  ~ClientsUntilRefused() { Join(); }

  ClientsUntilRefused(const ClientsUntilRefused&) = delete;
  ClientsUntilRefused& operator=(const ClientsUntilRefused&) = delete;

  // Waits for every client to be refused.
  void Join() {
    for (std::thread& t : threads_) {
      if (t.joinable()) t.join();
    }
  }

  // How many clients, and (after Join()) the status that ended client c.
  int size() const { return static_cast<int>(last_.size()); }
  const grpc::Status& last(int c) const { return last_[c]; }
  // The calls answered OK over all clients; while they run, so far.
  int answered() const {
    int total = 0;
    for (const std::atomic<int>& n : ok_) total += n;
    return total;
  }

 private:
  const Call call_;
  std::vector<std::atomic<int>> ok_;
  std::vector<grpc::Status> last_;
  std::vector<std::thread> threads_;
};

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_CLIENTS_UNTIL_REFUSED_H_

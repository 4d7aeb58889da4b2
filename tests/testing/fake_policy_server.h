#ifndef GCVLA_TESTS_TESTING_FAKE_POLICY_SERVER_H_
#define GCVLA_TESTS_TESTING_FAKE_POLICY_SERVER_H_

#include <grpcpp/server.h>

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::client::testing {

// A deterministic PolicyService on 127.0.0.1:<free port>, with gRPC's
// default health service. Each answer: next_state.blob = "s" + blob,
// step = number of 's' in the incoming blob; INVALID_ARGUMENT when the state
// is empty; waits (until cancelled, at most 5 s) when instruction == "slow";
// the next n requests fail with a chosen code after FailNext(n, code).
// Handlers run on gRPC's sync threads; what they saw is read under a lock.
class FakePolicyServer final : public v1::PolicyService::Service {
 public:
  FakePolicyServer();
  ~FakePolicyServer() override;

  std::string address() const;
  void SetServing(bool serving);
  // The next `requests` Act or stream requests fail with `code` (message
  // "injected failure"), and are not counted in steps_seen().
  void FailNext(int requests, grpc::StatusCode code);

  // The step of every answered request, in arrival order.
  std::vector<int64_t> steps_seen() const;
  // The most recent request the server received.
  v1::ActRequest last_request() const;
  int streams_opened() const;
  // Every ReportOutcome received: (episode id, success), in order.
  std::vector<std::pair<std::string, bool>> outcomes() const;

  grpc::Status Act(grpc::ServerContext* context, const v1::ActRequest* request,
                   v1::ActResponse* response) override;
  grpc::Status StreamActions(
      grpc::ServerContext* context,
      grpc::ServerReaderWriter<v1::ActResponse, v1::ActRequest>* stream)
      override;
  grpc::Status GetModelInfo(grpc::ServerContext* context,
                            const v1::GetModelInfoRequest* request,
                            v1::ModelInfo* info) override;
  grpc::Status ReportOutcome(grpc::ServerContext* context,
                             const v1::ReportOutcomeRequest* request,
                             v1::ReportOutcomeResponse* response) override;

 private:
  grpc::Status Answer(grpc::ServerContext* context,
                      const v1::ActRequest& request, v1::ActResponse* response);

  int port_ = 0;
  std::unique_ptr<grpc::Server> server_;
  mutable absl::Mutex mu_;
  std::vector<int64_t> steps_seen_ ABSL_GUARDED_BY(mu_);
  v1::ActRequest last_request_ ABSL_GUARDED_BY(mu_);
  int streams_opened_ ABSL_GUARDED_BY(mu_) = 0;
  std::vector<std::pair<std::string, bool>> outcomes_ ABSL_GUARDED_BY(mu_);
  int fail_next_ ABSL_GUARDED_BY(mu_) = 0;
  grpc::StatusCode fail_code_ ABSL_GUARDED_BY(mu_) = grpc::StatusCode::OK;
};

}  // namespace gcvla::client::testing

#endif  // GCVLA_TESTS_TESTING_FAKE_POLICY_SERVER_H_

#include "tests/testing/fake_policy_server.h"

#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server_builder.h>

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace gcvla::client::testing {

FakePolicyServer::FakePolicyServer() {
  grpc::EnableDefaultHealthCheckService(true);
  grpc::ServerBuilder builder;
  builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(),
                           &port_);
  builder.RegisterService(this);
  server_ = builder.BuildAndStart();
}

FakePolicyServer::~FakePolicyServer() {
  server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
}

std::string FakePolicyServer::address() const {
  return absl::StrCat("127.0.0.1:", port_);
}

void FakePolicyServer::SetServing(bool serving) {
  server_->GetHealthCheckService()->SetServingStatus(serving);
}

void FakePolicyServer::FailNext(int requests, grpc::StatusCode code) {
  absl::MutexLock lock(&mu_);
  fail_next_ = requests;
  fail_code_ = code;
}

std::vector<int64_t> FakePolicyServer::steps_seen() const {
  absl::MutexLock lock(&mu_);
  return steps_seen_;
}

v1::ActRequest FakePolicyServer::last_request() const {
  absl::MutexLock lock(&mu_);
  return last_request_;
}

std::vector<std::pair<std::string, bool>> FakePolicyServer::outcomes() const {
  absl::MutexLock lock(&mu_);
  return outcomes_;
}

grpc::Status FakePolicyServer::ReportOutcome(
    grpc::ServerContext*, const v1::ReportOutcomeRequest* request,
    v1::ReportOutcomeResponse*) {
  absl::MutexLock lock(&mu_);
  if (fail_next_ > 0) {
    --fail_next_;
    return grpc::Status(fail_code_, "injected failure");
  }
  outcomes_.emplace_back(request->episode_id(), request->success());
  return grpc::Status::OK;
}

int FakePolicyServer::streams_opened() const {
  absl::MutexLock lock(&mu_);
  return streams_opened_;
}

grpc::Status FakePolicyServer::Answer(grpc::ServerContext* context,
                                      const v1::ActRequest& request,
                                      v1::ActResponse* response) {
  {
    absl::MutexLock lock(&mu_);
    last_request_ = request;
    if (fail_next_ > 0) {
      --fail_next_;
      return grpc::Status(fail_code_, "injected failure");
    }
  }
  if (request.observation().state().empty()) {
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        "observation.state: expected 8 floats");
  }
  if (request.observation().instruction() == "slow") {
    const absl::Time give_up = absl::Now() + absl::Seconds(5);
    while (!context->IsCancelled() && absl::Now() < give_up) {
      absl::SleepFor(absl::Milliseconds(5));
    }
  }
  const std::string& blob = request.state().blob();
  const int64_t step = std::count(blob.begin(), blob.end(), 's');
  response->set_episode_id(request.episode_id());
  response->set_step(step);
  response->set_seed(request.options().seed());
  response->mutable_next_state()->set_blob("s" + blob);
  absl::MutexLock lock(&mu_);
  steps_seen_.push_back(step);
  return grpc::Status::OK;
}

grpc::Status FakePolicyServer::Act(grpc::ServerContext* context,
                                   const v1::ActRequest* request,
                                   v1::ActResponse* response) {
  return Answer(context, *request, response);
}

grpc::Status FakePolicyServer::StreamActions(
    grpc::ServerContext* context,
    grpc::ServerReaderWriter<v1::ActResponse, v1::ActRequest>* stream) {
  {
    absl::MutexLock lock(&mu_);
    ++streams_opened_;
  }
  v1::ActRequest request;
  while (stream->Read(&request)) {
    v1::ActResponse response;
    grpc::Status status = Answer(context, request, &response);
    if (!status.ok()) return status;
    if (!stream->Write(response)) break;
  }
  return grpc::Status::OK;
}

grpc::Status FakePolicyServer::GetModelInfo(
    grpc::ServerContext* context, const v1::GetModelInfoRequest* request,
    v1::ModelInfo* info) {
  info->set_config_name("fake");
  info->set_state_dim(8);
  info->set_image_size(32);
  return grpc::Status::OK;
}

}  // namespace gcvla::client::testing

#include "client/policy_client.h"

#include <google/protobuf/unknown_field_set.h>
#include <grpcpp/create_channel.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/byte_buffer.h>
#include <grpcpp/support/channel_arguments.h>

#include <algorithm>
#include <chrono>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "client/grpc_status.h"

namespace gcvla::client {
namespace {

// Debian ships neither grpc/health/v1/health.proto nor generated C++ health
// stubs (libgrpc++ only has the server side), and the wire contract stays in
// proto/. The two health messages are one field each, so the check goes
// through a GenericStub with hand-encoded bytes: the request for the overall
// server (service "") is the empty message.
constexpr char kHealthCheckMethod[] = "/grpc.health.v1.Health/Check";

// grpc.health.v1.HealthCheckResponse.ServingStatus values.
constexpr int kServingStatusUnknown = 0;
constexpr int kServingStatusServing = 1;

std::string ServingStatusName(int status) {
  switch (status) {
    case 0:
      return "UNKNOWN";
    case 1:
      return "SERVING";
    case 2:
      return "NOT_SERVING";
    case 3:
      return "SERVICE_UNKNOWN";
  }
  return absl::StrCat("unrecognized (", status, ")");
}

// Reads field 1 (`status`, varint) of a HealthCheckResponse; absent = UNKNOWN.
absl::StatusOr<int> ParseServingStatus(const std::string& bytes) {
  google::protobuf::UnknownFieldSet fields;
  if (!fields.ParseFromString(bytes)) {
    return absl::InternalError("malformed grpc.health.v1.HealthCheckResponse");
  }
  int status = kServingStatusUnknown;
  for (int i = 0; i < fields.field_count(); ++i) {
    const google::protobuf::UnknownField& field = fields.field(i);
    if (field.number() == 1 &&
        field.type() == google::protobuf::UnknownField::TYPE_VARINT) {
      status = static_cast<int>(field.varint());
    }
  }
  return status;
}

std::chrono::system_clock::time_point ToChrono(absl::Time t) {
  return absl::ToChronoTime(t);
}

}  // namespace

absl::StatusOr<std::unique_ptr<PolicyClient>> PolicyClient::Create(
    const Options& options) {
  if (options.address.empty()) {
    return absl::InvalidArgumentError("address must not be empty");
  }
  if (options.timeout_ms <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("timeout_ms must be > 0, got ", options.timeout_ms));
  }
  if (options.max_message_bytes <= 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "max_message_bytes must be > 0, got ", options.max_message_bytes));
  }
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(options.max_message_bytes);
  std::shared_ptr<grpc::Channel> channel = grpc::CreateCustomChannel(
      options.address, grpc::InsecureChannelCredentials(), args);
  return std::unique_ptr<PolicyClient>(
      new PolicyClient(options, std::move(channel)));
}

PolicyClient::PolicyClient(const Options& options,
                           std::shared_ptr<grpc::Channel> channel)
    : options_(options),
      channel_(std::move(channel)),
      stub_(v1::PolicyService::NewStub(channel_)) {}

absl::StatusOr<v1::ActResponse> PolicyClient::Act(
    const v1::ActRequest& request) {
  grpc::ClientContext context;
  context.set_deadline(
      ToChrono(absl::Now() + absl::Milliseconds(options_.timeout_ms)));
  v1::ActResponse response;
  absl::Status status = ToAbslStatus(stub_->Act(&context, request, &response));
  if (!status.ok()) return status;
  return response;
}

absl::StatusOr<v1::ModelInfo> PolicyClient::GetModelInfo() {
  grpc::ClientContext context;
  context.set_deadline(
      ToChrono(absl::Now() + absl::Milliseconds(options_.timeout_ms)));
  v1::ModelInfo info;
  absl::Status status = ToAbslStatus(
      stub_->GetModelInfo(&context, v1::GetModelInfoRequest(), &info));
  if (!status.ok()) return status;
  return info;
}

std::unique_ptr<ActStream> PolicyClient::OpenStream() {
  return std::make_unique<ActStream>(stub_.get());
}

absl::Status PolicyClient::WaitForServing(absl::Duration max_wait) {
  const absl::Time give_up = absl::Now() + max_wait;
  constexpr absl::Duration kPollInterval = absl::Milliseconds(50);
  absl::Status last = absl::UnavailableError("no health check was answered");
  while (true) {
    // A check never outlives the wait, nor the per-call timeout.
    const absl::Time check_deadline = std::min(
        give_up, absl::Now() + absl::Milliseconds(options_.timeout_ms));
    if (check_deadline <= absl::Now()) break;
    last = CheckHealthOnce(check_deadline);
    if (last.ok() || absl::IsUnimplemented(last)) return last;
    const absl::Time next_poll = absl::Now() + kPollInterval;
    if (next_poll >= give_up) break;
    absl::SleepFor(next_poll - absl::Now());
  }
  return absl::DeadlineExceededError(absl::StrCat(
      "server at ", options_.address, " not SERVING after ",
      absl::FormatDuration(max_wait), "; last: ", last.ToString()));
}

absl::Status PolicyClient::CheckHealthOnce(absl::Time deadline) {
  grpc::GenericStub stub(channel_);
  grpc::ClientContext context;
  context.set_deadline(ToChrono(deadline));
  // Without this a check while the server is still starting fails at once
  // instead of waiting for the connection within its deadline.
  context.set_wait_for_ready(true);
  // A default ByteBuffer is "no message" to gRPC; the empty message is one
  // empty slice.
  const grpc::Slice empty;
  const grpc::ByteBuffer request(&empty, 1);
  grpc::ByteBuffer response;
  grpc::Status rpc_status;
  absl::Notification done;
  stub.UnaryCall(&context, kHealthCheckMethod, grpc::StubOptions(), &request,
                 &response, [&](grpc::Status status) {
                   rpc_status = std::move(status);
                   done.Notify();
                 });
  done.WaitForNotification();
  if (!rpc_status.ok()) return ToAbslStatus(rpc_status);

  std::vector<grpc::Slice> slices;
  std::string bytes;
  if (response.Length() > 0 && response.Dump(&slices).ok()) {
    for (const grpc::Slice& slice : slices) {
      bytes.append(reinterpret_cast<const char*>(slice.begin()), slice.size());
    }
  }
  absl::StatusOr<int> serving = ParseServingStatus(bytes);
  if (!serving.ok()) return serving.status();
  if (*serving != kServingStatusServing) {
    return absl::UnavailableError(
        absl::StrCat("health status ", ServingStatusName(*serving)));
  }
  return absl::OkStatus();
}

}  // namespace gcvla::client

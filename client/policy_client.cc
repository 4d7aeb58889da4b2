#include "client/policy_client.h"

#include <google/protobuf/unknown_field_set.h>
#include <grpcpp/create_channel.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/byte_buffer.h>
#include <grpcpp/support/channel_arguments.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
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

// The whole file named by option `option`; NOT_FOUND naming both.
absl::StatusOr<std::string> ReadOptionFile(const char* option,
                                           const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream bytes;
  if (in) bytes << in.rdbuf();
  if (!in || in.bad()) {
    return absl::NotFoundError(absl::StrCat(
        option, " ", path, ": cannot read (", std::strerror(errno), ")"));
  }
  return bytes.str();
}

// The bearer token from Options: auth_token, or the one word in
// auth_token_file; empty when neither is set.
absl::StatusOr<std::string> TokenOf(const PolicyClient::Options& o) {
  if (!o.auth_token.empty() && !o.auth_token_file.empty()) {
    return absl::InvalidArgumentError(
        "auth_token and auth_token_file are both set; give one");
  }
  std::string token = o.auth_token;
  const std::string source =
      o.auth_token_file.empty()
          ? "auth_token"
          : absl::StrCat("auth_token_file ", o.auth_token_file);
  if (!o.auth_token_file.empty()) {
    absl::StatusOr<std::string> text =
        ReadOptionFile("auth_token_file", o.auth_token_file);
    if (!text.ok()) return text.status();
    token = std::string(absl::StripAsciiWhitespace(*text));
    if (token.empty()) {
      return absl::InvalidArgumentError(absl::StrCat(source, ": is empty"));
    }
  }
  for (char c : token) {
    if (c < 0x21 || c > 0x7e) {
      return absl::InvalidArgumentError(absl::StrCat(
          source,
          ": the token has a space or non-printable character; the file "
          "holds only the token, not the server's `<token> <roles>` line"));
    }
  }
  return token;
}

// TLS trusting tls_ca_file, presenting tls_cert_file when it is set.
absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> TlsCredentials(
    const PolicyClient::Options& o) {
  grpc::SslCredentialsOptions ssl;
  absl::StatusOr<std::string> ca = ReadOptionFile("tls_ca_file", o.tls_ca_file);
  if (!ca.ok()) return ca.status();
  ssl.pem_root_certs = *std::move(ca);
  if (!o.tls_cert_file.empty()) {
    absl::StatusOr<std::string> cert =
        ReadOptionFile("tls_cert_file", o.tls_cert_file);
    if (!cert.ok()) return cert.status();
    absl::StatusOr<std::string> key =
        ReadOptionFile("tls_key_file", o.tls_key_file);
    if (!key.ok()) return key.status();
    ssl.pem_cert_chain = *std::move(cert);
    ssl.pem_private_key = *std::move(key);
  }
  return grpc::SslCredentials(ssl);
}

// Transport credentials from Options, with the bearer token as call
// credentials on every call when `token` is not empty.
absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> MakeCredentials(
    const PolicyClient::Options& o, const std::string& target,
    const std::string& token) {
  if (o.tls_cert_file.empty() != o.tls_key_file.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(o.tls_cert_file.empty() ? "tls_key_file" : "tls_cert_file",
                     " is set but ",
                     o.tls_cert_file.empty() ? "tls_cert_file" : "tls_key_file",
                     " is empty: a client certificate needs its key"));
  }
  if (!o.tls_cert_file.empty() && o.tls_ca_file.empty()) {
    return absl::InvalidArgumentError(
        "tls_cert_file needs tls_ca_file: a client certificate is only "
        "sent over TLS");
  }
  std::shared_ptr<grpc::ChannelCredentials> transport;
  if (!o.tls_ca_file.empty()) {
    absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> tls =
        TlsCredentials(o);
    if (!tls.ok()) return tls.status();
    transport = *std::move(tls);
  } else if (!token.empty()) {
    if (!IsLoopbackTarget(target)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "a bearer token without tls_ca_file is sent only to a loopback "
          "address, not to \"",
          o.address, "\": over plaintext anyone on the path can read it"));
    }
    transport = grpc::experimental::LocalCredentials(LOCAL_TCP);
  } else {
    return grpc::InsecureChannelCredentials();
  }
  if (token.empty()) return transport;
  return grpc::CompositeChannelCredentials(transport,
                                           grpc::AccessTokenCredentials(token));
}

}  // namespace

absl::StatusOr<std::unique_ptr<PolicyClient>> PolicyClient::Create(
    const Options& options) {
  absl::StatusOr<ChannelTarget> target = ParseAddress(options.address);
  if (!target.ok()) return target.status();
  if (options.timeout_ms <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("timeout_ms must be > 0, got ", options.timeout_ms));
  }
  if (options.max_message_bytes <= 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "max_message_bytes must be > 0, got ", options.max_message_bytes));
  }
  if (absl::Status retry = ValidateRetryPolicy(options.retry); !retry.ok()) {
    return retry;
  }
  absl::StatusOr<std::string> token = TokenOf(options);
  if (!token.ok()) return token.status();
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> credentials =
      MakeCredentials(options, target->target, *token);
  if (!credentials.ok()) return credentials.status();
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(options.max_message_bytes);
  if (target->balanced) args.SetServiceConfigJSON(kBalancedServiceConfig);
  std::shared_ptr<grpc::Channel> channel =
      grpc::CreateCustomChannel(target->target, *credentials, args);
  return std::unique_ptr<PolicyClient>(
      new PolicyClient(options, *std::move(target), std::move(channel)));
}

PolicyClient::PolicyClient(const Options& options, ChannelTarget target,
                           std::shared_ptr<grpc::Channel> channel)
    : options_(options),
      target_(std::move(target)),
      channel_(std::move(channel)),
      stub_(v1::PolicyService::NewStub(channel_)) {}

template <typename Response>
absl::StatusOr<Response> PolicyClient::CallUnary(
    const std::function<grpc::Status(grpc::ClientContext*, Response*)>& rpc) {
  const absl::Time deadline =
      absl::Now() + absl::Milliseconds(options_.timeout_ms);
  int retries = 0;
  absl::StatusOr<Response> answer = CallWithRetries<Response>(
      options_.retry, deadline,
      [&]() -> absl::StatusOr<Response> {
        grpc::ClientContext context;
        context.set_deadline(ToChrono(deadline));
        Response response;
        absl::Status status = ToAbslStatus(rpc(&context, &response));
        if (!status.ok()) return status;
        return response;
      },
      &retries);
  CountRetries(retries);
  return answer;
}

absl::StatusOr<v1::ModelSpec> PolicyClient::ParseModelSpec(
    absl::string_view text) {
  const std::pair<absl::string_view, absl::string_view> name_version =
      absl::StrSplit(text, absl::MaxSplits(':', 1));
  v1::ModelSpec spec;
  int64_t version = 0;
  const bool has_version = text.find(':') != absl::string_view::npos;
  if (name_version.first.empty() ||
      (has_version &&
       (!absl::SimpleAtoi(name_version.second, &version) || version < 1))) {
    return absl::InvalidArgumentError(
        absl::StrCat("model: \"", text,
                     "\" is not \"name\" or \"name:version\" (version >= 1)"));
  }
  spec.set_name(std::string(name_version.first));
  spec.set_version(version);
  return spec;
}

absl::StatusOr<v1::ActResponse> PolicyClient::Act(
    const v1::ActRequest& request) {
  return CallUnary<v1::ActResponse>(
      [&](grpc::ClientContext* context, v1::ActResponse* response) {
        return stub_->Act(context, request, response);
      });
}

absl::StatusOr<v1::ModelInfo> PolicyClient::GetModelInfo() {
  return CallUnary<v1::ModelInfo>(
      [&](grpc::ClientContext* context, v1::ModelInfo* info) {
        v1::GetModelInfoRequest request;
        *request.mutable_model() = options_.model;
        return stub_->GetModelInfo(context, request, info);
      });
}

absl::Status PolicyClient::ReportOutcome(const std::string& episode_id,
                                         bool success) {
  v1::ReportOutcomeRequest request;
  request.set_episode_id(episode_id);
  request.set_success(success);
  return CallUnary<v1::ReportOutcomeResponse>(
             [&](grpc::ClientContext* context,
                 v1::ReportOutcomeResponse* response) {
               return stub_->ReportOutcome(context, request, response);
             })
      .status();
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

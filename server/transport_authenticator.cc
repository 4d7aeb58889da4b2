#include "server/transport_authenticator.h"

#include <grpc/slice.h>

#include <string>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/strip.h"

namespace gcvla {
namespace {

constexpr absl::string_view kServicePrefix = "/gcvla.v1.PolicyService/";

absl::string_view View(const grpc_slice& slice) {
  return absl::string_view(
      reinterpret_cast<const char*>(GRPC_SLICE_START_PTR(slice)),
      GRPC_SLICE_LENGTH(slice));
}

// The Rpc a method path names; nullopt for one the service does not have
// (gRPC answers it UNIMPLEMENTED, unparsed).
std::optional<Rpc> RpcOfPath(absl::string_view path) {
  if (!absl::ConsumePrefix(&path, kServicePrefix)) return std::nullopt;
  for (int rpc = 0; rpc < kNumRpcs; ++rpc) {
    if (static_cast<Rpc>(rpc) == Rpc::kOpenpi) continue;  // not a gRPC method
    if (path == RpcName(static_cast<Rpc>(rpc))) return static_cast<Rpc>(rpc);
  }
  return std::nullopt;
}

}  // namespace

TransportAuthenticator::TransportAuthenticator(
    std::shared_ptr<const AuthTokens> tokens)
    : tokens_(std::move(tokens)) {}

absl::Status TransportAuthenticator::Check(
    absl::string_view path,
    std::optional<absl::string_view> authorization) const {
  // Every method of the service, one it lacks included: without a token a
  // caller learns nothing about which methods exist.
  if (!absl::StartsWith(path, kServicePrefix)) return absl::OkStatus();
  absl::Status verdict = tokens_->Authenticate(authorization).status();
  if (!verdict.ok() && observer_) {
    if (std::optional<Rpc> rpc = RpcOfPath(path)) observer_(*rpc, verdict);
  }
  return verdict;
}

void TransportAuthenticator::Process(void* state, grpc_auth_context*,
                                     const grpc_metadata* md, size_t num_md,
                                     grpc_process_auth_metadata_done_cb done,
                                     void* user_data) {
  const auto* self = static_cast<const TransportAuthenticator*>(state);
  absl::string_view path;
  std::optional<absl::string_view> authorization;
  for (size_t i = 0; i < num_md; ++i) {
    const absl::string_view key = View(md[i].key);
    if (key == ":path") path = View(md[i].value);
    if (key == "authorization") authorization = View(md[i].value);
  }
  const absl::Status verdict = self->Check(path, authorization);
  if (verdict.ok()) {
    // Nothing consumed: the service reads `authorization` again for roles.
    done(user_data, nullptr, 0, nullptr, 0, GRPC_STATUS_OK, nullptr);
    return;
  }
  const std::string message(verdict.message());
  done(user_data, nullptr, 0, nullptr, 0,
       static_cast<grpc_status_code>(verdict.code()), message.c_str());
}

void TransportAuthenticator::InstallOn(
    std::shared_ptr<TransportAuthenticator> authenticator,
    grpc_server_credentials* credentials) {
  // The credentials own one reference, released by `destroy`.
  auto* owned =
      new std::shared_ptr<TransportAuthenticator>(std::move(authenticator));
  grpc_auth_metadata_processor processor;
  processor.process = [](void* state, grpc_auth_context* context,
                         const grpc_metadata* md, size_t num_md,
                         grpc_process_auth_metadata_done_cb done,
                         void* user_data) {
    Process(static_cast<std::shared_ptr<TransportAuthenticator>*>(state)->get(),
            context, md, num_md, done, user_data);
  };
  processor.destroy = [](void* state) {
    delete static_cast<std::shared_ptr<TransportAuthenticator>*>(state);
  };
  processor.state = owned;
  grpc_server_credentials_set_auth_metadata_processor(credentials, processor);
}

}  // namespace gcvla

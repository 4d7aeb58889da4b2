#include "server/grpc_transport.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/resource_quota.h>

#include <algorithm>
#include <limits>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

// Keepalive enforcement: a client may ping at most every 10 s; the third
// ping too early closes its connection. The server pings a connection idle
// for a minute and drops it when no answer comes within 20 s (a peer gone
// without a FIN).
constexpr int kMinClientPingIntervalMs = 10000;
constexpr int kMaxPingStrikes = 2;
constexpr int kKeepaliveTimeMs = 60000;
constexpr int kKeepaliveTimeoutMs = 20000;
constexpr int64_t kMinMemoryQuotaBytes = int64_t{1} << 20;

// gRPC channel arguments are ints.
int ClampToInt(int64_t value) {
  return static_cast<int>(
      std::min<int64_t>(value, std::numeric_limits<int>::max()));
}

// Reflection for this server only. Linking grpc++_reflection registers its
// plugin for every ServerBuilder in the process (a static initializer), so
// the plugin is removed here when off and added when on.
class ReflectionOption : public grpc::ServerBuilderOption {
 public:
  explicit ReflectionOption(bool enabled) : enabled_(enabled) {}
  void UpdateArguments(grpc::ChannelArguments*) override {}
  void UpdatePlugins(std::vector<std::unique_ptr<grpc::ServerBuilderPlugin>>*
                         plugins) override {
    auto reflection =
        std::make_unique<grpc::reflection::ProtoServerReflectionPlugin>();
    const std::string name = reflection->name();
    plugins->erase(
        std::remove_if(plugins->begin(), plugins->end(),
                       [&](const auto& p) { return p->name() == name; }),
        plugins->end());
    if (enabled_) plugins->push_back(std::move(reflection));
  }

 private:
  const bool enabled_;
};

}  // namespace

absl::Status TransportOptions::Validate() const {
  const std::pair<const char*, int64_t> at_least_one[] = {
      {"max_message_bytes", max_message_bytes},
      {"max_concurrent_streams", max_concurrent_streams},
      {"max_connection_idle_ms", max_connection_idle_ms},
  };
  for (const auto& [name, value] : at_least_one) {
    if (value < 1) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be at least 1, got ", value));
    }
  }
  const std::pair<const char*, int64_t> not_negative[] = {
      {"max_connection_age_ms", max_connection_age_ms},
      {"max_connection_age_grace_ms", max_connection_age_grace_ms},
  };
  for (const auto& [name, value] : not_negative) {
    if (value < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be >= 0, got ", value));
    }
  }
  if (memory_quota_bytes < kMinMemoryQuotaBytes) {
    return absl::InvalidArgumentError(absl::StrCat(
        "memory_quota_bytes must be at least ", kMinMemoryQuotaBytes,
        " (1 MiB), got ", memory_quota_bytes));
  }
  return absl::OkStatus();
}

absl::StatusOr<GrpcServer> StartGrpcServer(
    const TransportOptions& options,
    std::shared_ptr<grpc::ServerCredentials> credentials, bool reflection,
    grpc::Service* service) {
  if (absl::Status valid = options.Validate(); !valid.ok()) return valid;
  grpc::EnableDefaultHealthCheckService(true);
  grpc::ServerBuilder builder;
  builder.SetOption(std::make_unique<ReflectionOption>(reflection));
  GrpcServer started;
  builder.AddListeningPort(options.listen_address, std::move(credentials),
                           &started.port);
  // gRPC sets SO_REUSEPORT by default: a second server on a taken port would
  // start and silently share its calls. Refuse instead.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  grpc::ResourceQuota quota("gcvla_transport");
  quota.Resize(static_cast<size_t>(options.memory_quota_bytes));
  builder.SetResourceQuota(quota);
  builder.SetMaxReceiveMessageSize(options.max_message_bytes);
  builder.SetMaxSendMessageSize(options.max_message_bytes);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS,
                             options.max_concurrent_streams);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_IDLE_MS,
                             ClampToInt(options.max_connection_idle_ms));
  if (options.max_connection_age_ms > 0) {
    builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_AGE_MS,
                               ClampToInt(options.max_connection_age_ms));
    builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_AGE_GRACE_MS,
                               ClampToInt(options.max_connection_age_grace_ms));
  }
  builder.AddChannelArgument(
      GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS,
      kMinClientPingIntervalMs);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, kMaxPingStrikes);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, kKeepaliveTimeMs);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS,
                             kKeepaliveTimeoutMs);
  builder.RegisterService(service);
  started.server = builder.BuildAndStart();
  if (!started.server || started.port == 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot listen on ", options.listen_address));
  }
  return started;
}

}  // namespace gcvla

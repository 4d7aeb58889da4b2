#ifndef GCVLA_CLIENT_CHANNEL_TARGET_H_
#define GCVLA_CLIENT_CHANNEL_TARGET_H_

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla::client {

// What a client's `address` becomes on the gRPC channel.
struct ChannelTarget {
  // The target grpc::CreateChannel gets.
  std::string target;
  // Several replicas behind one channel: calls spread over them round robin
  // (each call may land on another replica) and a replica whose
  // grpc.health.v1 status is not SERVING (draining, stalled) is skipped.
  bool balanced = false;
};

// The service config of a balanced channel (gRPC's service-config JSON).
inline constexpr char kBalancedServiceConfig[] =
    R"({"loadBalancingConfig":[{"round_robin":{}}],)"
    R"("healthCheckConfig":{"serviceName":""}})";

// The address rules, the same in the C++ and the Python client:
//  - A target with a scheme ("dns:///name:port", "ipv4:...", "ipv6:...",
//    "unix:...") goes to gRPC as is; "dns:" targets and multi-address
//    "ipv4:"/"ipv6:" ones (with a comma) are balanced. A dns: target
//    balances over every address the name resolves to (a Kubernetes
//    headless Service) and follows them as they change.
//  - Two or more comma-separated `host:port` entries: each host an IPv4
//    literal, a bracketed IPv6 literal or `localhost` (127.0.0.1), all of
//    one family; they become one "ipv4:"/"ipv6:" target, balanced.
//  - Otherwise one `host:port`, as is: gRPC's default pick_first.
// INVALID_ARGUMENT quoting the entry at fault.
absl::StatusOr<ChannelTarget> ParseAddress(absl::string_view address);

// Every address of `target` (as ParseAddress gives it, or one host:port) is
// a loopback address or localhost.
bool IsLoopbackTarget(absl::string_view target);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_CHANNEL_TARGET_H_

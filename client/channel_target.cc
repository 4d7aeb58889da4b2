#include "client/channel_target.h"

#include <arpa/inet.h>
#include <netinet/in.h>

#include <algorithm>
#include <vector>

#include "absl/algorithm/container.h"
#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace gcvla::client {
namespace {

// The target schemes gRPC resolves that an address may name. Anything else
// before a colon is a host ("localhost:50051").
constexpr absl::string_view kSchemes[] = {
    "dns:", "ipv4:", "ipv6:", "unix:", "unix-abstract:"};

bool HasScheme(absl::string_view address, absl::string_view* scheme) {
  for (absl::string_view s : kSchemes) {
    if (absl::StartsWith(address, s)) {
      *scheme = s;
      return true;
    }
  }
  return false;
}

// One `host:port` entry of an address list, as "ipv4:"/"ipv6:" take it.
struct Entry {
  std::string host_port;  // "127.0.0.1:1" or "[::1]:1"
  bool ipv6 = false;
};

absl::Status EntryError(absl::string_view entry, absl::string_view why) {
  return absl::InvalidArgumentError(
      absl::StrCat("address entry \"", entry, "\": ", why));
}

// 4 or 6 for an IP literal inet_pton reads (no IPv6 zone), else 0.
int IpVersion(absl::string_view host) {
  const std::string text(host);
  in_addr v4;
  in6_addr v6;
  if (inet_pton(AF_INET, text.c_str(), &v4) == 1) return 4;
  if (inet_pton(AF_INET6, text.c_str(), &v6) == 1) return 6;
  return 0;
}

bool IsPort(absl::string_view text, int* port) {
  return !text.empty() && absl::c_all_of(text, absl::ascii_isdigit) &&
         absl::SimpleAtoi(text, port) && *port >= 1 && *port <= 65535;
}

absl::StatusOr<Entry> ParseEntry(absl::string_view raw) {
  const absl::string_view entry = absl::StripAsciiWhitespace(raw);
  if (entry.empty()) {
    return absl::InvalidArgumentError(
        "address has an empty entry (a list is host:port,host:port,...)");
  }
  absl::string_view scheme;
  if (HasScheme(entry, &scheme)) {
    return EntryError(entry, "a list entry is host:port, without a scheme");
  }
  const size_t colon = entry.rfind(':');
  if (colon == absl::string_view::npos || colon == 0 ||
      (absl::StartsWith(entry, "[") && entry[colon - 1] != ']')) {
    return EntryError(entry, "expected host:port");
  }
  const absl::string_view host = entry.substr(0, colon);
  int port = 0;
  if (!IsPort(entry.substr(colon + 1), &port)) {
    return EntryError(entry, "the port must be 1..65535");
  }
  Entry out;
  if (absl::StartsWith(host, "[") && absl::EndsWith(host, "]")) {
    if (IpVersion(host.substr(1, host.size() - 2)) == 6) {
      out.ipv6 = true;
      out.host_port = absl::StrCat(host, ":", port);
      return out;
    }
  } else if (absl::StrContains(host, ':')) {
    return EntryError(entry, "an IPv6 literal needs brackets ([::1]:50051)");
  } else if (host == "localhost") {
    out.host_port = absl::StrCat("127.0.0.1:", port);
    return out;
  } else if (IpVersion(host) == 4) {
    out.host_port = absl::StrCat(host, ":", port);
    return out;
  }
  return EntryError(
      entry, absl::StrCat("a list takes IP literals ([v6] bracketed) or "
                          "localhost; for a host name use dns:///",
                          entry,
                          ", which balances over every address the name "
                          "resolves to (a Kubernetes headless Service)"));
}

// The host of "host:port", "[v6]:port" or "[v6]"; a bare "::1" or a host
// without a port is all host.
absl::string_view HostOf(absl::string_view entry) {
  if (absl::StartsWith(entry, "[")) {
    return entry.substr(0, entry.find(']') + 1);
  }
  if (std::count(entry.begin(), entry.end(), ':') == 1) {
    return entry.substr(0, entry.find(':'));
  }
  return entry;
}

// localhost, an IPv4 literal in 127.0.0.0/8 or the IPv6 literal ::1 (a
// name that merely starts with "127." is not).
bool IsLoopbackHost(absl::string_view host) {
  absl::ConsumePrefix(&host, "[");
  absl::ConsumeSuffix(&host, "]");
  if (host == "localhost") return true;
  const std::string text(host);
  in_addr v4;
  in6_addr v6;
  if (inet_pton(AF_INET, text.c_str(), &v4) == 1) {
    return (ntohl(v4.s_addr) >> 24) == 127;
  }
  return inet_pton(AF_INET6, text.c_str(), &v6) == 1 &&
         IN6_IS_ADDR_LOOPBACK(&v6);
}

}  // namespace

absl::StatusOr<ChannelTarget> ParseAddress(absl::string_view address) {
  if (absl::StripAsciiWhitespace(address).empty()) {
    return absl::InvalidArgumentError("address must not be empty");
  }
  absl::string_view scheme;
  if (HasScheme(address, &scheme)) {
    const bool balanced =
        scheme == "dns:" || ((scheme == "ipv4:" || scheme == "ipv6:") &&
                             absl::StrContains(address, ','));
    return ChannelTarget{std::string(address), balanced};
  }
  if (!absl::StrContains(address, ',')) {
    return ChannelTarget{std::string(address), false};
  }
  std::vector<std::string> host_ports;
  bool first_ipv6 = false;
  for (absl::string_view raw : absl::StrSplit(address, ',')) {
    absl::StatusOr<Entry> entry = ParseEntry(raw);
    if (!entry.ok()) return entry.status();
    if (host_ports.empty()) {
      first_ipv6 = entry->ipv6;
    } else if (entry->ipv6 != first_ipv6) {
      return EntryError(absl::StripAsciiWhitespace(raw),
                        "a list is all IPv4 or all IPv6; mixed families "
                        "need a dns:/// name");
    }
    host_ports.push_back(entry->host_port);
  }
  return ChannelTarget{absl::StrCat(first_ipv6 ? "ipv6:" : "ipv4:",
                                    absl::StrJoin(host_ports, ",")),
                       true};
}

bool IsLoopbackTarget(absl::string_view target) {
  absl::string_view scheme;
  if (HasScheme(target, &scheme)) {
    if (scheme != "dns:" && scheme != "ipv4:" && scheme != "ipv6:") {
      return false;
    }
    target.remove_prefix(scheme.size());
    // dns:[//authority/]host:port
    const size_t slash = target.rfind('/');
    if (slash != absl::string_view::npos) target.remove_prefix(slash + 1);
  }
  if (target.empty()) return false;
  for (absl::string_view entry : absl::StrSplit(target, ',')) {
    if (!IsLoopbackHost(HostOf(absl::StripAsciiWhitespace(entry)))) {
      return false;
    }
  }
  return true;
}

}  // namespace gcvla::client

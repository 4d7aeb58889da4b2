// TLS, mTLS and bearer tokens end to end: a PolicyServer on a
// FakePolicyModel (no libtorch) and the C++ PolicyClient over loopback, with
// a throw-away PKI that openssl makes for this run
// (tests/testing/make_test_certs.sh: a CA, a server certificate for
// 127.0.0.1/localhost, a client certificate, and an unrelated CA with its own
// client certificate). Every refusal is checked by code and message.
#include <gmock/gmock.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "client/policy_client.h"
#include "server/policy_server.h"
#include "server/read_file.h"
#include "server/server_security.h"
#include "tests/server/serving_test_util.h"

namespace gcvla {
namespace {

using client::PolicyClient;
using ::testing::HasSubstr;

constexpr char kClientToken[] = "client-only-token-0123456789abcdef";
constexpr char kPriorityToken[] = "priority-token-0123456789abcdef";
constexpr char kAdminToken[] = "admin-only-token-0123456789abcdef";

// Per process: ctest runs each test of this binary as its own process, in
// parallel, and each writes its own PKI.
std::string Pki(const std::string& file) {
  return absl::StrCat(::testing::TempDir(), "/gcvla_secure_server_test.",
                      getpid(), "/", file);
}

// The whole file; empty when it cannot be read.
std::string ReadAll(const std::string& path) {
  return ReadFileToString(path).value_or("");
}

class SecureServerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const std::string command =
        absl::StrCat(GCVLA_SOURCE_DIR, "/tests/testing/make_test_certs.sh ",
                     Pki(""), " 2>&1");
    ASSERT_EQ(std::system(command.c_str()), 0) << command;
    std::ofstream(Pki("tokens.txt")) << "# the test's tokens\n"
                                     << kClientToken << " client\n"
                                     << kPriorityToken << " client,priority\n"
                                     << kAdminToken << " admin\n";
    ASSERT_EQ(chmod(Pki("tokens.txt").c_str(), 0600), 0);
  }

  // The fake model on a free port, warmed up (health SERVING).
  static std::unique_ptr<PolicyServer> Start(PolicyServer::Options options) {
    options.transport.listen_address = "127.0.0.1:0";
    std::unique_ptr<PolicyServer> server =
        testing_util::StartFakeServer(options);
    if (server != nullptr) {
      EXPECT_TRUE(server->Warmup().ok());
    }
    return server;
  }

  static PolicyServer::Options Tls() {
    PolicyServer::Options options;
    options.security.tls.tls_cert_file = Pki("server.pem");
    options.security.tls.tls_key_file = Pki("server.key");
    return options;
  }

  static PolicyServer::Options Mtls() {
    PolicyServer::Options options = Tls();
    options.security.tls.tls_client_ca_file = Pki("ca.pem");
    return options;
  }

  static PolicyServer::Options TlsWithTokens() {
    PolicyServer::Options options = Tls();
    options.security.auth_token_file = Pki("tokens.txt");
    // So that ReportOutcome has somewhere to write (CallEveryRpc).
    options.rollout.directory = ::testing::TempDir() + "secure_server_rollouts";
    return options;
  }

  // A client of `server` trusting `ca` ("" = plaintext).
  static PolicyClient::Options ClientOptions(const PolicyServer& server,
                                             const std::string& ca) {
    PolicyClient::Options options;
    options.address = absl::StrCat("127.0.0.1:", server.port());
    options.timeout_ms = 10000;
    if (!ca.empty()) options.tls_ca_file = Pki(ca);
    return options;
  }

  static std::unique_ptr<PolicyClient> Connect(
      const PolicyClient::Options& options) {
    absl::StatusOr<std::unique_ptr<PolicyClient>> client =
        PolicyClient::Create(options);
    EXPECT_TRUE(client.ok()) << client.status();
    return client.ok() ? *std::move(client) : nullptr;
  }

  static std::unique_ptr<PolicyClient> ConnectWithToken(
      const PolicyServer& server, const std::string& token) {
    PolicyClient::Options options = ClientOptions(server, "ca.pem");
    options.auth_token = token;
    return Connect(options);
  }

  static v1::ActRequest Request(v1::Priority priority = v1::PRIORITY_NORMAL) {
    v1::ActRequest request =
        testing_util::MakeSyntheticRequest("secure-episode", 1);
    request.set_priority(priority);
    return request;
  }

  // Act, GetModelInfo and the first message of a stream, each with its code.
  static std::vector<absl::Status> CallEveryRpc(PolicyClient& client,
                                                const v1::ActRequest& request) {
    return {client.Act(request).status(), client.GetModelInfo().status(),
            client.OpenStream()->Act(request).status(),
            client.ReportOutcome(request.episode_id(), true)};
  }
};

// requests_total{rpc, code} read from the server's exposition text.
double RequestsTotal(const PolicyServer& server, const std::string& rpc,
                     const std::string& code) {
  const std::string series = absl::StrCat("gcvla_requests_total{rpc=\"", rpc,
                                          "\",code=\"", code, "\"} ");
  std::istringstream text(server.MetricsText());
  for (std::string line; std::getline(text, line);) {
    if (line.rfind(series, 0) == 0) {
      return std::stod(line.substr(series.size()));
    }
  }
  ADD_FAILURE() << "no series " << series;
  return -1;
}

// One unary call of `method` on `channel` with raw bytes, without a token.
grpc::Status CallRaw(const std::shared_ptr<grpc::Channel>& channel,
                     const std::string& method, const std::string& bytes,
                     std::string* response_bytes) {
  grpc::GenericStub stub(channel);
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() +
                       std::chrono::seconds(10));
  const grpc::Slice slice(bytes);
  const grpc::ByteBuffer request(&slice, 1);
  grpc::ByteBuffer response;
  grpc::Status status;
  absl::Notification done;
  stub.UnaryCall(&context, method, grpc::StubOptions(), &request, &response,
                 [&](grpc::Status s) {
                   status = std::move(s);
                   done.Notify();
                 });
  done.WaitForNotification();
  std::vector<grpc::Slice> slices;
  response_bytes->clear();
  if (status.ok() && response.Dump(&slices).ok()) {
    for (const grpc::Slice& s : slices) {
      response_bytes->append(reinterpret_cast<const char*>(s.begin()),
                             s.size());
    }
  }
  return status;
}

// ServerReflectionInfo with one list_services request (field 7, ""), as a
// unary call: the reflection service answers it and ends the stream.
grpc::Status ListServices(const PolicyServer& server, std::string* reply) {
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = ReadAll(Pki("ca.pem"));
  return CallRaw(
      grpc::CreateChannel(absl::StrCat("127.0.0.1:", server.port()),
                          grpc::SslCredentials(ssl)),
      "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
      std::string("\x3a\x00", 2), reply);
}

TEST_F(SecureServerTest, ClientTrustingTheCaIsServedOverTls) {
  auto server = Start(Tls());
  ASSERT_NE(server, nullptr);
  auto client = Connect(ClientOptions(*server, "ca.pem"));
  absl::StatusOr<v1::ActResponse> response = client->Act(Request());
  ASSERT_TRUE(response.ok()) << response.status();
  EXPECT_EQ(response->step(), 0);
  absl::StatusOr<v1::ActResponse> streamed =
      client->OpenStream()->Act(Request());
  ASSERT_TRUE(streamed.ok()) << streamed.status();
  EXPECT_THAT(streamed->actions().values(),
              ::testing::ElementsAreArray(response->actions().values()));
}

TEST_F(SecureServerTest, PlaintextClientOfATlsServerIsUnavailable) {
  auto server = Start(Tls());
  ASSERT_NE(server, nullptr);
  auto client = Connect(ClientOptions(*server, ""));
  EXPECT_EQ(client->GetModelInfo().status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(client->Act(Request()).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(RequestsTotal(*server, "Act", "OK"), 0);
}

TEST_F(SecureServerTest, ClientTrustingAnotherCaIsUnavailable) {
  auto server = Start(Tls());
  ASSERT_NE(server, nullptr);
  auto client = Connect(ClientOptions(*server, "other_ca.pem"));
  EXPECT_EQ(client->GetModelInfo().status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(RequestsTotal(*server, "GetModelInfo", "OK"), 0);
}

TEST_F(SecureServerTest, MtlsRefusesAClientWithoutACertificate) {
  auto server = Start(Mtls());
  ASSERT_NE(server, nullptr);
  auto client = Connect(ClientOptions(*server, "ca.pem"));
  EXPECT_EQ(client->GetModelInfo().status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(RequestsTotal(*server, "GetModelInfo", "OK"), 0);
}

TEST_F(SecureServerTest, MtlsRefusesACertificateFromAnotherCa) {
  auto server = Start(Mtls());
  ASSERT_NE(server, nullptr);
  PolicyClient::Options options = ClientOptions(*server, "ca.pem");
  options.tls_cert_file = Pki("other_client.pem");
  options.tls_key_file = Pki("other_client.key");
  auto client = Connect(options);
  EXPECT_EQ(client->GetModelInfo().status().code(),
            absl::StatusCode::kUnavailable);
}

TEST_F(SecureServerTest, MtlsServesAClientCertificateFromTheCa) {
  auto server = Start(Mtls());
  ASSERT_NE(server, nullptr);
  PolicyClient::Options options = ClientOptions(*server, "ca.pem");
  options.tls_cert_file = Pki("client.pem");
  options.tls_key_file = Pki("client.key");
  auto client = Connect(options);
  absl::StatusOr<v1::ModelInfo> info = client->GetModelInfo();
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->config_name(), "tiny");
  EXPECT_TRUE(client->Act(Request()).ok());
}

TEST_F(SecureServerTest, CallsWithoutATokenAreUnauthenticated) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  auto client = Connect(ClientOptions(*server, "ca.pem"));
  for (const absl::Status& status : CallEveryRpc(*client, Request())) {
    EXPECT_EQ(status.code(), absl::StatusCode::kUnauthenticated) << status;
    EXPECT_EQ(status.message(),
              "authorization: missing; send metadata `authorization: Bearer "
              "<token>`");
  }
}

TEST_F(SecureServerTest, AnUnknownTokenIsUnauthenticated) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  // One character off a known token.
  std::string near_miss = kPriorityToken;
  near_miss.back() = 'x';
  auto client = ConnectWithToken(*server, near_miss);
  for (const absl::Status& status : CallEveryRpc(*client, Request())) {
    EXPECT_EQ(status.code(), absl::StatusCode::kUnauthenticated) << status;
    EXPECT_EQ(status.message(), "authorization: unknown bearer token");
  }
}

TEST_F(SecureServerTest, AClientTokenServesEveryRpc) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  auto client = ConnectWithToken(*server, kClientToken);
  for (const absl::Status& status : CallEveryRpc(*client, Request())) {
    EXPECT_TRUE(status.ok()) << status;
  }
}

TEST_F(SecureServerTest, PriorityHighNeedsThePriorityRole) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  auto client_only = ConnectWithToken(*server, kClientToken);
  const v1::ActRequest high = Request(v1::PRIORITY_HIGH);
  for (const absl::Status& status :
       {client_only->Act(high).status(),
        client_only->OpenStream()->Act(high).status()}) {
    EXPECT_EQ(status.code(), absl::StatusCode::kPermissionDenied) << status;
    EXPECT_EQ(status.message(),
              "priority: PRIORITY_HIGH needs the priority role");
  }
  auto priority = ConnectWithToken(*server, kPriorityToken);
  EXPECT_TRUE(priority->Act(high).ok());
  EXPECT_TRUE(priority->OpenStream()->Act(high).ok());
}

TEST_F(SecureServerTest, AStreamIsRefusedAtItsFirstHighPriorityMessage) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  auto client = ConnectWithToken(*server, kClientToken);
  std::unique_ptr<client::ActStream> stream = client->OpenStream();
  absl::StatusOr<v1::ActResponse> first = stream->Act(Request());
  ASSERT_TRUE(first.ok()) << first.status();
  v1::ActRequest second = Request(v1::PRIORITY_HIGH);
  *second.mutable_state() = first->next_state();
  EXPECT_EQ(stream->Act(second).status().code(),
            absl::StatusCode::kPermissionDenied);
}

TEST_F(SecureServerTest, ATokenWithoutTheClientRoleIsPermissionDenied) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  auto admin = ConnectWithToken(*server, kAdminToken);
  for (const absl::Status& status : CallEveryRpc(*admin, Request())) {
    EXPECT_EQ(status.code(), absl::StatusCode::kPermissionDenied) << status;
    EXPECT_THAT(status.message(),
                HasSubstr("authorization: the token lacks the client role"));
  }
}

TEST_F(SecureServerTest, RefusedCallsAreCountedWithTheirCode) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  auto anonymous = Connect(ClientOptions(*server, "ca.pem"));
  auto client_only = ConnectWithToken(*server, kClientToken);
  EXPECT_FALSE(anonymous->Act(Request()).ok());
  EXPECT_FALSE(anonymous->Act(Request()).ok());
  EXPECT_FALSE(client_only->Act(Request(v1::PRIORITY_HIGH)).ok());
  EXPECT_TRUE(client_only->Act(Request()).ok());
  EXPECT_EQ(RequestsTotal(*server, "Act", "UNAUTHENTICATED"), 2);
  EXPECT_EQ(RequestsTotal(*server, "Act", "PERMISSION_DENIED"), 1);
  EXPECT_EQ(RequestsTotal(*server, "Act", "OK"), 1);
  EXPECT_THAT(server->MetricsText(),
              ::testing::HasSubstr(
                  "gcvla_rejected_requests_total{reason=\"unauthorized\"} 3"));
}

TEST_F(SecureServerTest, HealthNeedsNoToken) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  auto anonymous = Connect(ClientOptions(*server, "ca.pem"));
  EXPECT_TRUE(anonymous->WaitForServing(absl::Seconds(10)).ok());
  EXPECT_EQ(anonymous->GetModelInfo().status().code(),
            absl::StatusCode::kUnauthenticated);
}

TEST_F(SecureServerTest, ReflectionIsOffByDefaultWithTokens) {
  auto server = Start(TlsWithTokens());
  ASSERT_NE(server, nullptr);
  std::string reply;
  EXPECT_EQ(ListServices(*server, &reply).error_code(),
            grpc::StatusCode::UNIMPLEMENTED);
}

TEST_F(SecureServerTest, ReflectionIsOnByDefaultWithoutTokens) {
  auto server = Start(Tls());
  ASSERT_NE(server, nullptr);
  std::string reply;
  const grpc::Status status = ListServices(*server, &reply);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_THAT(reply, HasSubstr("gcvla.v1.PolicyService"));
}

TEST_F(SecureServerTest, ReflectionOnWithTokensNeedsNoToken) {
  PolicyServer::Options options = TlsWithTokens();
  options.security.reflection = true;
  auto server = Start(options);
  ASSERT_NE(server, nullptr);
  std::string reply;
  const grpc::Status status = ListServices(*server, &reply);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_THAT(reply, HasSubstr("gcvla.v1.PolicyService"));
}

TEST_F(SecureServerTest, ReflectionCanBeTurnedOffWithoutTokens) {
  PolicyServer::Options options = Tls();
  options.security.reflection = false;
  auto server = Start(options);
  ASSERT_NE(server, nullptr);
  std::string reply;
  EXPECT_EQ(ListServices(*server, &reply).error_code(),
            grpc::StatusCode::UNIMPLEMENTED);
}

TEST_F(SecureServerTest, TokensOverPlaintextLoopbackUseLocalCredentials) {
  PolicyServer::Options options;
  options.security.auth_token_file = Pki("tokens.txt");
  auto server = Start(options);
  ASSERT_NE(server, nullptr);
  PolicyClient::Options client_options = ClientOptions(*server, "");
  std::ofstream(Pki("client_token.txt")) << kPriorityToken << "\n";
  client_options.auth_token_file = Pki("client_token.txt");
  auto client = Connect(client_options);
  EXPECT_TRUE(client->Act(Request(v1::PRIORITY_HIGH)).ok());
  auto anonymous = Connect(ClientOptions(*server, ""));
  EXPECT_EQ(anonymous->Act(Request()).status().code(),
            absl::StatusCode::kUnauthenticated);
}

TEST_F(SecureServerTest, ClientRefusesATokenOverPlaintextBeyondLoopback) {
  PolicyClient::Options options;
  options.address = "10.1.2.3:50051";
  options.auth_token = kClientToken;
  const absl::Status status = PolicyClient::Create(options).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(),
              HasSubstr("a bearer token without tls_ca_file is sent only to "
                        "a loopback address, not to \"10.1.2.3:50051\""));
}

TEST_F(SecureServerTest, ClientRefusesInconsistentCredentialOptions) {
  std::ofstream(Pki("server_line_token.txt")) << kClientToken << " client\n";
  struct Case {
    PolicyClient::Options options;
    std::string message;
  };
  std::vector<Case> cases(5);
  cases[0].options.tls_cert_file = Pki("client.pem");
  cases[0].message =
      "tls_cert_file is set but tls_key_file is empty: a client certificate "
      "needs its key";
  cases[1].options.tls_cert_file = Pki("client.pem");
  cases[1].options.tls_key_file = Pki("client.key");
  cases[1].message =
      "tls_cert_file needs tls_ca_file: a client certificate is only sent "
      "over TLS";
  cases[2].options.auth_token = kClientToken;
  cases[2].options.auth_token_file = Pki("client_token.txt");
  cases[2].message = "auth_token and auth_token_file are both set; give one";
  cases[3].options.auth_token_file = Pki("server_line_token.txt");
  cases[3].message = absl::StrCat(
      "auth_token_file ", Pki("server_line_token.txt"),
      ": the token has a space or non-printable character; the file holds "
      "only the token, not the server's `<token> <roles>` line");
  cases[4].options.tls_ca_file = Pki("missing.pem");
  cases[4].message = absl::StrCat("tls_ca_file ", Pki("missing.pem"),
                                  ": cannot read (No such file or directory)");
  for (const Case& c : cases) {
    const absl::Status status = PolicyClient::Create(c.options).status();
    EXPECT_FALSE(status.ok());
    EXPECT_EQ(status.message(), c.message);
  }
}

TEST_F(SecureServerTest, StartRefusesBadTlsFilesNamingTheOptionAndPath) {
  struct Case {
    PolicyServer::Options options;
    std::string message;
  };
  std::vector<Case> cases;
  cases.push_back({Tls(), ""});
  cases.back().options.security.tls.tls_cert_file = Pki("missing.pem");
  cases.back().message =
      absl::StrCat("tls_cert_file ", Pki("missing.pem"),
                   ": cannot read (No such file or directory)");
  cases.push_back({Tls(), ""});
  cases.back().options.security.tls.tls_key_file = Pki("client.key");
  cases.back().message =
      absl::StrCat("tls_key_file ", Pki("client.key"),
                   ": is not the key of the certificate in tls_cert_file ",
                   Pki("server.pem"));
  cases.push_back({Tls(), ""});
  cases.back().options.security.tls.tls_cert_file = Pki("tokens.txt");
  cases.back().message = absl::StrCat("tls_cert_file ", Pki("tokens.txt"),
                                      ": no PEM certificate in it");
  // A certificate given as the key (private to the server, as a key must
  // be, so that its contents are what is refused).
  std::ofstream(Pki("cert_as_key.pem")) << ReadAll(Pki("server.pem"));
  ASSERT_EQ(chmod(Pki("cert_as_key.pem").c_str(), 0600), 0);
  cases.push_back({Tls(), ""});
  cases.back().options.security.tls.tls_key_file = Pki("cert_as_key.pem");
  cases.back().message = absl::StrCat("tls_key_file ", Pki("cert_as_key.pem"),
                                      ": no unencrypted PEM private key in it");
  cases.push_back({Mtls(), ""});
  cases.back().options.security.tls.tls_client_ca_file = Pki("server.key");
  cases.back().message = absl::StrCat("tls_client_ca_file ", Pki("server.key"),
                                      ": no PEM certificate in it");
  cases.push_back({PolicyServer::Options(), ""});
  cases.back().options.security.tls.tls_client_ca_file = Pki("ca.pem");
  cases.back().message =
      "tls_client_ca_file needs tls_cert_file and tls_key_file: client "
      "certificates are checked in the TLS handshake";
  cases.push_back({PolicyServer::Options(), ""});
  cases.back().options.security.tls.tls_key_file = Pki("server.key");
  cases.back().message =
      "tls_key_file is set but tls_cert_file is empty: TLS needs both the "
      "certificate chain and its private key";
  for (Case& c : cases) {
    c.options.transport.listen_address = "127.0.0.1:0";
    const absl::Status status =
        PolicyServer::Start(c.options, testing_util::MakeFakeModel()).status();
    EXPECT_FALSE(status.ok());
    EXPECT_EQ(status.message(), c.message);
  }
}

TEST_F(SecureServerTest, StartRefusesABadTokenFileNamingFileAndLine) {
  std::ofstream(Pki("bad_tokens.txt"))
      << kClientToken << " client\n"
      << kPriorityToken << " client,superuser\n";
  ASSERT_EQ(chmod(Pki("bad_tokens.txt").c_str(), 0600), 0);
  PolicyServer::Options options = Tls();
  options.transport.listen_address = "127.0.0.1:0";
  options.security.auth_token_file = Pki("bad_tokens.txt");
  const absl::Status status =
      PolicyServer::Start(options, testing_util::MakeFakeModel()).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(),
            absl::StrCat("auth_token_file ", Pki("bad_tokens.txt"),
                         ":2: unknown role \"superuser\"; roles are client, "
                         "priority, admin"));
}

// Issue 28 item 7: every file that holds a secret (bearer tokens, state
// keys, the TLS private key) stops the start when every user, or a group
// other than the server's own, may read it; each message names the flag,
// the path and the mode. The same files at 0600 start.
TEST_F(SecureServerTest, SecretFilesReadableByOthersStopTheStart) {
  const std::string keys = Pki("state_keys.txt");
  std::ofstream(keys) << std::string(64, 'a') << "\n";
  ASSERT_EQ(chmod(keys.c_str(), 0600), 0);
  struct Secret {
    const char* flag;
    std::string path;
    const char* holds;
  };
  const Secret secrets[] = {
      {"auth_token_file", Pki("tokens.txt"), "bearer tokens"},
      {"state_key_file", keys, "keys that sign episode states"},
      {"tls_key_file", Pki("server.key"), "the TLS private key"}};
  for (const Secret& secret : secrets) {
    for (const mode_t mode : {0644, 0604}) {
      ASSERT_EQ(chmod(secret.path.c_str(), mode), 0);
      SecurityOptions security = TlsWithTokens().security;
      security.state_key_file = keys;
      const absl::Status status = ServerSecurity::Load(security).status();
      ASSERT_EQ(chmod(secret.path.c_str(), 0600), 0);
      EXPECT_EQ(status.code(), absl::StatusCode::kPermissionDenied);
      EXPECT_EQ(status.message(),
                absl::StrCat(secret.flag, " ", secret.path,
                             ": every user may read it (mode 0", mode / 64,
                             (mode / 8) % 8, mode % 8, "), and it holds ",
                             secret.holds,
                             "; chmod 600 it (or 640 with the server's own "
                             "group)"));
    }
    // Group-readable, by a group that is not the server's.
    const gid_t other = getegid() + 4242;
    ASSERT_EQ(chown(secret.path.c_str(), -1, other), 0);
    ASSERT_EQ(chmod(secret.path.c_str(), 0640), 0);
    SecurityOptions security = TlsWithTokens().security;
    security.state_key_file = keys;
    const absl::Status status = ServerSecurity::Load(security).status();
    ASSERT_EQ(chown(secret.path.c_str(), -1, getegid()), 0);
    EXPECT_EQ(status.code(), absl::StatusCode::kPermissionDenied);
    EXPECT_THAT(status.message(), HasSubstr(absl::StrCat(
                                      secret.flag, " ", secret.path, ": group ",
                                      other, " may read it (mode 0640)")));
    // The server's own group may (a Kubernetes Secret with fsGroup).
    security = TlsWithTokens().security;
    security.state_key_file = keys;
    const absl::Status own_group = ServerSecurity::Load(security).status();
    EXPECT_TRUE(own_group.ok()) << secret.flag << ": " << own_group;
    ASSERT_EQ(chmod(secret.path.c_str(), 0600), 0);
  }
  SecurityOptions security = TlsWithTokens().security;
  security.state_key_file = keys;
  EXPECT_TRUE(ServerSecurity::Load(security).ok());
}

}  // namespace
}  // namespace gcvla

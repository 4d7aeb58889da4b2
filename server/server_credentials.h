// MakeServerCredentials: the gRPC listening port's transport security from
// PEM files. No certificate: plaintext. A certificate chain and its key: TLS.
// A client CA as well: mTLS, every client must present a certificate that CA
// signed (GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY). The
// files are read and checked once, here: a missing file, one with no PEM
// certificate, or a key that does not belong to the certificate is refused
// with a message naming the option and the path, rather than leaving gRPC to
// fail the listen without a reason. With a TransportAuthenticator, the
// port checks each gcvla.v1.PolicyService call's bearer token before any of
// its messages is parsed (server/transport_authenticator.h). Stateless; safe
// from any thread.
#ifndef GCVLA_SERVER_SERVER_CREDENTIALS_H_
#define GCVLA_SERVER_SERVER_CREDENTIALS_H_

#include <grpcpp/security/server_credentials.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "server/transport_authenticator.h"

namespace gcvla {

// Paths named as PolicyServer::Options and gcvla_server's flags name them.
struct TlsFiles {
  std::string tls_cert_file;       // PEM chain, leaf first; empty: plaintext
  std::string tls_key_file;        // PEM private key of the leaf
  std::string tls_client_ca_file;  // PEM CA bundle; empty: no client certs
};

// INVALID_ARGUMENT for a combination that cannot work (a key without a
// certificate, a client CA without TLS) or a file that does not parse;
// NOT_FOUND for a file that cannot be read. `authenticator` null: no token
// check at the transport.
absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(
    const TlsFiles& files,
    std::shared_ptr<TransportAuthenticator> authenticator = nullptr);

}  // namespace gcvla

#endif  // GCVLA_SERVER_SERVER_CREDENTIALS_H_

#include "server/server_credentials.h"

#include <grpc/grpc.h>
#include <grpc/grpc_security.h>
#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/x509.h>

#include <cstdlib>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/read_file.h"

namespace gcvla {
namespace {

using Bio = std::unique_ptr<BIO, decltype(&BIO_free)>;
using X509Ptr = std::unique_ptr<X509, decltype(&X509_free)>;
using KeyPtr = std::unique_ptr<EVP_PKEY, decltype(&EVP_PKEY_free)>;

// A port's credentials made from gRPC's core ones (plaintext or TLS), so
// that an auth metadata processor can be set on either: the C++
// InsecureServerCredentials() refuses one (it asserts).
class CoreServerCredentials final : public grpc::ServerCredentials {
 public:
  // The base class's constructor initializes gRPC, which the core calls
  // that make the credentials to Adopt() need.
  CoreServerCredentials() = default;
  ~CoreServerCredentials() override {
    if (credentials_ != nullptr) grpc_server_credentials_release(credentials_);
  }
  void Adopt(grpc_server_credentials* credentials) {
    credentials_ = credentials;
  }
  void SetAuthMetadataProcessor(
      const std::shared_ptr<grpc::AuthMetadataProcessor>&) override {
    // TransportAuthenticator::InstallOn sets the core processor instead.
    std::abort();
  }

 private:
  int AddPortToServer(const std::string& address,
                      grpc_server* server) override {
    return grpc_server_add_http2_port(server, address.c_str(), credentials_);
  }

  grpc_server_credentials* credentials_ = nullptr;
};

Bio MemoryBio(const std::string& pem) {
  return Bio(BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size())),
             &BIO_free);
}

// Refuses to prompt on the terminal for an encrypted key's passphrase.
int NoPassphrase(char*, int, int, void*) { return 0; }

// The contents of option `option`'s file; its errors name the option. A
// `secret` (the private key) must be readable by its owner and the
// server's own group only (server/read_file.h).
absl::StatusOr<std::string> ReadOptionFile(const char* option,
                                           const std::string& path,
                                           bool secret = false) {
  absl::StatusOr<std::string> pem =
      secret ? ReadSecretFile(path, "the TLS private key")
             : ReadFileToString(path);
  if (!pem.ok()) {
    return absl::Status(pem.status().code(),
                        absl::StrCat(option, " ", pem.status().message()));
  }
  return pem;
}

// The first certificate of a PEM bundle, or null.
X509Ptr FirstCertificate(const std::string& pem) {
  Bio bio = MemoryBio(pem);
  X509Ptr cert(PEM_read_bio_X509(bio.get(), nullptr, nullptr, nullptr),
               &X509_free);
  ERR_clear_error();
  return cert;
}

absl::Status CheckCombination(const TlsFiles& files) {
  if (files.tls_cert_file.empty() != files.tls_key_file.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        files.tls_cert_file.empty() ? "tls_key_file" : "tls_cert_file",
        " is set but ",
        files.tls_cert_file.empty() ? "tls_cert_file" : "tls_key_file",
        " is empty: TLS needs both the certificate chain and its private "
        "key"));
  }
  if (!files.tls_client_ca_file.empty() && files.tls_cert_file.empty()) {
    return absl::InvalidArgumentError(
        "tls_client_ca_file needs tls_cert_file and tls_key_file: client "
        "certificates are checked in the TLS handshake");
  }
  return absl::OkStatus();
}

// The key must be the certificate's, or every handshake would fail.
absl::Status CheckKeyPair(const TlsFiles& files, const std::string& cert_pem,
                          const std::string& key_pem) {
  X509Ptr cert = FirstCertificate(cert_pem);
  if (cert == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat(
        "tls_cert_file ", files.tls_cert_file, ": no PEM certificate in it"));
  }
  Bio bio = MemoryBio(key_pem);
  KeyPtr key(
      PEM_read_bio_PrivateKey(bio.get(), nullptr, &NoPassphrase, nullptr),
      &EVP_PKEY_free);
  ERR_clear_error();
  if (key == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("tls_key_file ", files.tls_key_file,
                     ": no unencrypted PEM private key in it"));
  }
  const bool matches = X509_check_private_key(cert.get(), key.get()) == 1;
  ERR_clear_error();
  if (!matches) {
    return absl::InvalidArgumentError(
        absl::StrCat("tls_key_file ", files.tls_key_file,
                     ": is not the key of the certificate in tls_cert_file ",
                     files.tls_cert_file));
  }
  return absl::OkStatus();
}

// Core TLS credentials from checked PEM files.
absl::StatusOr<grpc_server_credentials*> MakeTlsCredentials(
    const TlsFiles& files) {
  absl::StatusOr<std::string> cert =
      ReadOptionFile("tls_cert_file", files.tls_cert_file);
  if (!cert.ok()) return cert.status();
  absl::StatusOr<std::string> key =
      ReadOptionFile("tls_key_file", files.tls_key_file, /*secret=*/true);
  if (!key.ok()) return key.status();
  if (absl::Status pair = CheckKeyPair(files, *cert, *key); !pair.ok()) {
    return pair;
  }
  std::string ca;
  if (!files.tls_client_ca_file.empty()) {
    absl::StatusOr<std::string> read =
        ReadOptionFile("tls_client_ca_file", files.tls_client_ca_file);
    if (!read.ok()) return read.status();
    if (FirstCertificate(*read) == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("tls_client_ca_file ", files.tls_client_ca_file,
                       ": no PEM certificate in it"));
    }
    ca = *std::move(read);
  }
  grpc_ssl_pem_key_cert_pair pair = {key->c_str(), cert->c_str()};
  // Copies what it is given.
  grpc_server_credentials* credentials = grpc_ssl_server_credentials_create_ex(
      ca.empty() ? nullptr : ca.c_str(), &pair, 1,
      ca.empty() ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                 : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY,
      nullptr);
  if (credentials == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("tls_cert_file ", files.tls_cert_file,
                     ": gRPC refused the certificate and key"));
  }
  return credentials;
}

}  // namespace

absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(
    const TlsFiles& files,
    std::shared_ptr<TransportAuthenticator> authenticator) {
  if (absl::Status combination = CheckCombination(files); !combination.ok()) {
    return combination;
  }
  auto port = std::make_shared<CoreServerCredentials>();
  grpc_server_credentials* credentials = nullptr;
  if (files.tls_cert_file.empty()) {
    credentials = grpc_insecure_server_credentials_create();
  } else {
    absl::StatusOr<grpc_server_credentials*> tls = MakeTlsCredentials(files);
    if (!tls.ok()) return tls.status();
    credentials = *tls;
  }
  port->Adopt(credentials);
  if (authenticator != nullptr) {
    TransportAuthenticator::InstallOn(std::move(authenticator), credentials);
  }
  return port;
}

}  // namespace gcvla

#include "server/server_credentials.h"

#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/x509.h>

#include <utility>

#include "absl/strings/str_cat.h"
#include "server/read_file.h"

namespace gcvla {
namespace {

using Bio = std::unique_ptr<BIO, decltype(&BIO_free)>;
using X509Ptr = std::unique_ptr<X509, decltype(&X509_free)>;
using KeyPtr = std::unique_ptr<EVP_PKEY, decltype(&EVP_PKEY_free)>;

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

}  // namespace

absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(
    const TlsFiles& files) {
  if (absl::Status combination = CheckCombination(files); !combination.ok()) {
    return combination;
  }
  if (files.tls_cert_file.empty()) return grpc::InsecureServerCredentials();
  absl::StatusOr<std::string> cert =
      ReadOptionFile("tls_cert_file", files.tls_cert_file);
  if (!cert.ok()) return cert.status();
  absl::StatusOr<std::string> key =
      ReadOptionFile("tls_key_file", files.tls_key_file, /*secret=*/true);
  if (!key.ok()) return key.status();
  if (absl::Status pair = CheckKeyPair(files, *cert, *key); !pair.ok()) {
    return pair;
  }
  grpc::SslServerCredentialsOptions options(
      GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE);
  options.pem_key_cert_pairs.push_back({*std::move(key), *std::move(cert)});
  if (!files.tls_client_ca_file.empty()) {
    absl::StatusOr<std::string> ca =
        ReadOptionFile("tls_client_ca_file", files.tls_client_ca_file);
    if (!ca.ok()) return ca.status();
    if (FirstCertificate(*ca) == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("tls_client_ca_file ", files.tls_client_ca_file,
                       ": no PEM certificate in it"));
    }
    options.pem_root_certs = *std::move(ca);
    options.client_certificate_request =
        GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
  }
  return grpc::SslServerCredentials(options);
}

}  // namespace gcvla

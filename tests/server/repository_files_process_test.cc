// The gcvla_server binary on a model repository into which the triggers of
// issue 28 item 4 are published as new versions of a serving model: a
// manifest.json that is a symlink to /dev/zero, one nested 10^6 deep, one
// that is a FIFO, a safetensors header nested 10^6 deep, and a ~2 KB
// config with the largest sizes it may state. Each fails its version with a
// bounded reason; version 1 keeps serving, the server's RSS stays flat, and
// the poll goes on (a good version published after them serves).
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <string>
#include <thread>

#include "gcvla/v1/policy.grpc.pb.h"
#include "gmock/gmock.h"
#include "models/package/manifest.h"
#include "models/package/sha256.h"
#include "nlohmann/json.hpp"
#include "tests/testing/raw_http.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/server_process.h"

namespace gcvla {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

const std::string kShipped =
    std::string(GCVLA_SOURCE_DIR) + "/sim/packages/tiny-sim-reach";

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void WriteText(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}

// Builds version `version` of model "arm" under a name the server skips,
// lets `edit` change it, then renames it into place (one poll sees it whole).
template <typename Edit>
void Publish(const std::string& repo, int version, Edit edit) {
  const std::string staging = repo + "/arm/." + std::to_string(version);
  fs::create_directories(staging);
  for (const char* file : {kConfigFile, kWeightsFile, kManifestFile}) {
    fs::copy_file(kShipped + "/" + file, staging + "/" + file);
  }
  edit(staging);
  fs::rename(staging, repo + "/arm/" + std::to_string(version));
}

void Replace(const std::string& path, const std::function<void()>& make) {
  fs::remove(path);
  make();
}

// tiny-sim-reach's config with every size at the largest value allowed,
// and a manifest that records it (and the package's own weights) exactly.
void LargestSizes(const std::string& dir) {
  nlohmann::json c = nlohmann::json::parse(ReadText(dir + "/config.json"));
  c["vlm"] = {{"hidden_dim", 8192},
              {"num_heads", 128},
              {"mlp_dim", 32768},
              {"backbone_layers", 128},
              {"gc_layers", 128}};
  c["action_expert"] = {{"hidden_dim", 8192},
                        {"num_heads", 128},
                        {"mlp_dim", 32768},
                        {"layers", 128}};
  c["gc"] = {{"codebook_size", 65536}, {"codebook_dim", 4096}};
  c["gcrf"]["hidden_dim"] = 8192;
  c["gcrf"]["context_part_dim"] = 4096;
  const std::string config = c.dump();
  WriteText(dir + "/config.json", config);
  WriteText(dir + "/manifest.json",
            ManifestJson(config, ReadText(dir + "/model.safetensors")));
}

// The package's weights behind a header nested 10^6 deep, recorded exactly.
void DeepHeader(const std::string& dir) {
  const std::string header =
      std::string(1000000, '[') + std::string(1000000, ']');
  std::string weights(8, '\0');
  const uint64_t header_bytes = header.size();
  std::memcpy(weights.data(), &header_bytes, 8);
  weights += header;
  WriteText(dir + "/model.safetensors", weights);
  WriteText(dir + "/manifest.json",
            ManifestJson(ReadText(dir + "/config.json"), weights));
}

class RepositoryServer {
 public:
  explicit RepositoryServer(const std::string& repo)
      : process_(GCVLA_SERVER_BINARY,
                 {"--model_repository=" + repo, "--repository_poll_s=0.2",
                  "--version_policy=latest:1"}) {}

  void WaitServing() {
    ASSERT_TRUE(process_.started());
    stub_ = v1::PolicyService::NewStub(grpc::CreateChannel(
        process_.address(), grpc::InsecureChannelCredentials()));
    const grpc::Status status = testing_util::AwaitModelInfo(*stub_, &info_);
    ASSERT_TRUE(status.ok()) << status.error_message();
  }
  // version -> its status, for model "arm".
  std::map<int64_t, v1::ModelVersionStatus> Versions() {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(10));
    v1::ListModelsResponse list;
    std::map<int64_t, v1::ModelVersionStatus> out;
    if (!stub_->ListModels(&context, v1::ListModelsRequest(), &list).ok()) {
      return out;
    }
    for (const v1::ModelStatus& model : list.models()) {
      for (const v1::ModelVersionStatus& v : model.versions()) {
        if (model.name() == "arm") out[v.version()] = v;
      }
    }
    return out;
  }
  grpc::Status Act(v1::ActResponse* response) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::seconds(30));
    return stub_->Act(&context,
                      testing_util::MinimalActRequest(info_, "repo-files"),
                      response);
  }
  int64_t rss_kib() const {
    return testing_util::ResidentKib(std::to_string(process_.pid()));
  }

 private:
  testing_util::ServerProcess process_;
  std::unique_ptr<v1::PolicyService::Stub> stub_;
  v1::ModelInfo info_;
};

TEST(RepositoryFilesProcessTest, HostileVersionsFailAndTheServerKeepsPolling) {
  char dir[] = "/tmp/gcvla_repo_files_XXXXXX";
  ASSERT_NE(mkdtemp(dir), nullptr);
  const std::string repo = dir;
  Publish(repo, 1, [](const std::string&) {});
  RepositoryServer server(repo);
  ASSERT_NO_FATAL_FAILURE(server.WaitServing());
  const int64_t rss_before_kib = server.rss_kib();

  Publish(repo, 2, [](const std::string& d) {
    Replace(d + "/manifest.json",
            [&] { fs::create_symlink("/dev/zero", d + "/manifest.json"); });
  });
  Publish(repo, 3, [](const std::string& d) {
    WriteText(d + "/manifest.json",
              std::string(1000000, '[') + std::string(1000000, ']'));
  });
  Publish(repo, 4, [](const std::string& d) {
    Replace(d + "/manifest.json", [&] {
      ASSERT_EQ(mkfifo((d + "/manifest.json").c_str(), 0600), 0);
    });
  });
  Publish(repo, 5, DeepHeader);
  Publish(repo, 6, LargestSizes);
  const std::map<int64_t, std::string> expected = {
      {2, "resolves to /dev/zero, outside "},
      {3, "holds 2000000 bytes, more than the 65536 allowed"},
      {4, "is a FIFO, not a regular file"},
      {5, "model.safetensors: bad header: nested deeper than 32 levels"},
      {6,
       "parameters (" /* bytes of F32 weights), more than max_model_bytes */},
  };
  // latest:1 tries 6, then each next newest as the one before fails.
  int64_t max_rss_kib = rss_before_kib;
  std::map<int64_t, v1::ModelVersionStatus> versions;
  const auto deadline =
      std::chrono::steady_clock::now() + std::chrono::seconds(60);
  for (;;) {
    versions = server.Versions();
    max_rss_kib = std::max(max_rss_kib, server.rss_kib());
    int failed = 0;
    for (const auto& [version, text] : expected) {
      failed += versions.count(version) &&
                versions[version].state() == v1::MODEL_VERSION_STATE_FAILED;
    }
    if (failed == 5 || std::chrono::steady_clock::now() > deadline) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));  // a poll
  }
  for (const auto& [version, text] : expected) {
    ASSERT_EQ(versions[version].state(), v1::MODEL_VERSION_STATE_FAILED)
        << "version " << version << ": " << versions[version].reason();
    EXPECT_THAT(versions[version].reason(), HasSubstr(text))
        << "version " << version;
    EXPECT_LE(versions[version].reason().size(), 600u);
    std::fprintf(stderr, "version %lld: %s\n", static_cast<long long>(version),
                 versions[version].reason().c_str());
  }
  EXPECT_THAT(versions[6].reason(), HasSubstr("RESOURCE_EXHAUSTED"));
  EXPECT_EQ(versions[1].state(), v1::MODEL_VERSION_STATE_SERVING);
  v1::ActResponse response;
  const grpc::Status act = server.Act(&response);
  EXPECT_TRUE(act.ok()) << act.error_message();
  EXPECT_LT(max_rss_kib - rss_before_kib, 64 << 10)
      << "RSS before " << rss_before_kib << " KiB";

  // The maintenance thread is not stuck: a good version 7 serves.
  Publish(repo, 7, [](const std::string&) {});
  for (;;) {
    versions = server.Versions();
    if (versions[7].state() == v1::MODEL_VERSION_STATE_SERVING ||
        std::chrono::steady_clock::now() > deadline) {
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));  // a poll
  }
  EXPECT_EQ(versions[7].state(), v1::MODEL_VERSION_STATE_SERVING)
      << versions[7].reason();
  std::fprintf(stderr, "RSS %lld KiB before, %lld at most\n",
               static_cast<long long>(rss_before_kib),
               static_cast<long long>(max_rss_kib));
  fs::remove_all(repo);
}

}  // namespace
}  // namespace gcvla

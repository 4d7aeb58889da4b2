// gcvla_loadgen's --priority and --model: parsing (each error names the flag
// and quotes the value) and that every request of a run carries them, seen
// by an in-process fake PolicyService.
#include "client/loadgen/request_flags.h"

#include <gtest/gtest.h>

#include <memory>

#include "client/loadgen/load_generator.h"
#include "tests/testing/fake_policy_server.h"

namespace gcvla::loadgen {
namespace {

TEST(RequestFlagsTest, PriorityTakesTheWireNames) {
  EXPECT_EQ(ParsePriorityFlag("high").value(), v1::PRIORITY_HIGH);
  EXPECT_EQ(ParsePriorityFlag("normal").value(), v1::PRIORITY_NORMAL);
}

TEST(RequestFlagsTest, UnknownPriorityNamesTheFlagAndQuotesTheValue) {
  for (const char* bad : {"urgent", "HIGH", "unspecified", ""}) {
    absl::StatusOr<v1::Priority> priority = ParsePriorityFlag(bad);
    ASSERT_FALSE(priority.ok()) << bad;
    EXPECT_EQ(priority.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(priority.status().message(),
              absl::StrCat("--priority: unknown value \"", bad,
                           "\"; expected one of normal, high"));
  }
}

TEST(RequestFlagsTest, ModelIsNameOrNameAndVersion) {
  const v1::ModelSpec none = ParseModelFlag("").value();
  EXPECT_TRUE(none.name().empty());
  const v1::ModelSpec named = ParseModelFlag("arm").value();
  EXPECT_EQ(named.name(), "arm");
  EXPECT_EQ(named.version(), 0);
  const v1::ModelSpec versioned = ParseModelFlag("arm:3").value();
  EXPECT_EQ(versioned.name(), "arm");
  EXPECT_EQ(versioned.version(), 3);
}

TEST(RequestFlagsTest, BadModelNamesTheFlagAndQuotesTheValue) {
  for (const char* bad : {"arm:0", "arm:", ":3", "arm:x", "arm:-2"}) {
    absl::StatusOr<v1::ModelSpec> model = ParseModelFlag(bad);
    ASSERT_FALSE(model.ok()) << bad;
    EXPECT_EQ(model.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(model.status().message(),
              absl::StrCat("--model: \"", bad,
                           "\" is not \"name\" or \"name:version\" "
                           "(version >= 1)"));
  }
}

// Runs `requests` closed-loop requests against `server` with `client`'s
// priority and model.
RunResult RunAgainst(const client::testing::FakePolicyServer& server,
                     client::PolicyClient::Options client, int requests) {
  LoadGenerator::Options options;
  options.client = std::move(client);
  options.client.address = server.address();
  options.wait_for_server_s = 30;
  options.frames.image_size = 32;
  options.frames.num_frames = 2;
  std::unique_ptr<LoadGenerator> generator =
      LoadGenerator::Create(options).value();
  LoadGenerator::Load load;
  load.duration_s = 0;
  load.warmup_s = 0;
  load.max_requests = requests;
  return generator->Run(load).value();
}

TEST(RequestFlagsTest, EveryRequestCarriesThePriorityAndModel) {
  client::testing::FakePolicyServer server;
  client::PolicyClient::Options client;
  client.priority = ParsePriorityFlag("high").value();
  client.model = ParseModelFlag("arm:3").value();
  const RunResult result = RunAgainst(server, client, 3);
  EXPECT_EQ(result.requests_ok, 3);
  EXPECT_EQ(result.priority, "high");
  EXPECT_EQ(result.model, "arm:3");
  const v1::ActRequest last = server.last_request();
  EXPECT_EQ(last.priority(), v1::PRIORITY_HIGH);
  EXPECT_EQ(last.model().name(), "arm");
  EXPECT_EQ(last.model().version(), 3);
}

TEST(RequestFlagsTest, WithoutFlagsRequestsAreNormalForTheDefaultModel) {
  client::testing::FakePolicyServer server;
  const RunResult result =
      RunAgainst(server, client::PolicyClient::Options(), 2);
  EXPECT_EQ(result.requests_ok, 2);
  EXPECT_EQ(result.priority, "normal");
  EXPECT_EQ(result.model, "");
  const v1::ActRequest last = server.last_request();
  EXPECT_NE(last.priority(), v1::PRIORITY_HIGH);
  EXPECT_FALSE(last.has_model());
}

}  // namespace
}  // namespace gcvla::loadgen

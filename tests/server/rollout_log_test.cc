// The Stage-4 rollout log: its records as tests/golden/rollout_log.json
// describes them (the format the Python reader is held to as well:
// tests/python/test_golden_rollout_log.py), every field, floats that read
// back to the same float, escaped ids; shards and their rotation, concurrent
// appends, a directory that cannot be written; and through a served
// PolicyServer on a FakePolicyModel: one step record per computed request,
// ReportOutcome, collection mode's sigma reaching the model, and the flags'
// refusals.
#include "server/rollout_log.h"

#include <dirent.h>
#include <grpcpp/grpcpp.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_split.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "proto/enum_names.h"
#include "server/proto_enums.h"
#include "tests/server/serving_test_util.h"
#include "tests/testing/golden_file.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;
using testing_util::FakePolicyModel;

std::string FreshDirectory(const std::string& name) {
  const std::string dir = ::testing::TempDir() + "rollout_log_test_" + name +
                          "_" + std::to_string(getpid());
  std::system(("rm -rf '" + dir + "'").c_str());
  return dir;
}

std::vector<std::string> Shards(const std::string& dir) {
  std::vector<std::string> names;
  if (DIR* d = opendir(dir.c_str())) {
    while (dirent* e = readdir(d)) {
      // Shards only: other files of the directory are not the log's.
      if (std::string(e->d_name).rfind("rollouts-", 0) == 0) {
        names.push_back(e->d_name);
      }
    }
    closedir(d);
  }
  std::sort(names.begin(), names.end());
  return names;
}

std::vector<nlohmann::json> Records(const std::string& dir) {
  std::vector<nlohmann::json> records;
  for (const std::string& shard : Shards(dir)) {
    std::ifstream in(dir + "/" + shard);
    for (std::string line; std::getline(in, line);) {
      records.push_back(nlohmann::json::parse(line));
    }
  }
  return records;
}

ActResult SomeResult() {
  ActResult r;
  r.gcrf_context = {0.1f, -1e-7f, 3.4e38f, 1.0f / 3};
  r.mu = {0.25f, -0.5f};
  r.latent = {std::numeric_limits<float>::quiet_NaN(), 2.0f};
  r.intervened = true;
  r.router_decision = false;
  r.router_probability = 0.4931f;
  r.q_mu = -0.0123f;
  r.q_zero = 0.5f;
  r.mu_selected = true;
  return r;
}

// ---- tests/golden/rollout_log.json -----------------------------------------

const nlohmann::json& GoldenFormat() {
  static const nlohmann::json* golden =
      new nlohmann::json(testing_util::ReadGolden("rollout_log.json"));
  return *golden;
}

// A golden float: a number, or "NaN" / "Infinity" / "-Infinity".
float GoldenFloat(const nlohmann::json& value) {
  if (value.is_string()) {
    const std::string text = value.get<std::string>();
    if (text == "NaN") return std::numeric_limits<float>::quiet_NaN();
    EXPECT_TRUE(text == "Infinity" || text == "-Infinity") << text;
    return text == "Infinity" ? std::numeric_limits<float>::infinity()
                              : -std::numeric_limits<float>::infinity();
  }
  return static_cast<float>(value.get<double>());
}

std::vector<float> GoldenFloats(const nlohmann::json& values) {
  std::vector<float> out;
  for (const nlohmann::json& v : values) out.push_back(GoldenFloat(v));
  return out;
}

// The golden step record as the writer takes it: `result` holds what the
// record's ActResult fields carry.
RolloutStep GoldenStep(const nlohmann::json& record, ActResult* result) {
  result->gcrf_context = GoldenFloats(record.at("context"));
  result->mu = GoldenFloats(record.at("mu"));
  result->latent = GoldenFloats(record.at("latent"));
  result->intervened = record.at("intervened").get<bool>();
  result->router_decision = record.at("router_decision").get<bool>();
  result->router_probability = GoldenFloat(record.at("router_probability"));
  result->q_mu = GoldenFloat(record.at("q_mu"));
  result->q_zero = GoldenFloat(record.at("q_zero"));
  result->mu_selected = record.at("mu_selected").get<bool>();
  // The mode by the names every layer shares (proto/enum_names.h).
  absl::StatusOr<v1::GcrfMode> wire = ParseWireName<v1::GcrfMode>(
      record.at("gcrf_mode").get<std::string>(), "gcrf_mode");
  EXPECT_TRUE(wire.ok()) << wire.status();
  absl::StatusOr<GcrfMode> mode =
      FromProto(kGcrfModeRows, wire.value_or(v1::GCRF_MODE_ROUTER), "mode");
  EXPECT_TRUE(mode.ok()) << mode.status();
  return {record.at("tenant").get_ref<const std::string&>(),
          record.at("episode_id").get_ref<const std::string&>(),
          record.at("step").get<int64_t>(),
          mode.value_or(GcrfMode::kRouter),
          GoldenFloat(record.at("sigma")),
          result};
}

// The line RolloutLog writes for a golden record, at `time_unix_us`.
std::string WrittenLine(const nlohmann::json& record, int64_t time_unix_us) {
  if (record.at("kind") == "outcome") {
    return RolloutOutcomeRecord(
        record.at("tenant").get_ref<const std::string&>(),
        record.at("episode_id").get_ref<const std::string&>(),
        record.at("success").get<bool>(), time_unix_us);
  }
  ActResult result;
  const RolloutStep step = GoldenStep(record, &result);
  return RolloutStepRecord(
      step, record.at("fingerprint").get_ref<const std::string&>(),
      time_unix_us);
}

TEST(RolloutGoldenTest, EachRecordIsWrittenAsItsGoldenLine) {
  const nlohmann::json& records = GoldenFormat().at("records");
  const std::vector<std::string> lines =
      testing_util::ReadGoldenLines("rollout_log_records.jsonl");
  ASSERT_EQ(lines.size(), records.size());
  for (size_t i = 0; i < records.size(); ++i) {
    EXPECT_EQ(WrittenLine(records[i], records[i].at("time_unix_us")), lines[i])
        << "record " << i;
  }
}

TEST(RolloutGoldenTest, EachNonFiniteValueIsWrittenAsNull) {
  const nlohmann::json& refused = GoldenFormat().at("refused");
  const std::vector<std::string> lines =
      testing_util::ReadGoldenLines("rollout_log_refused.jsonl");
  ASSERT_EQ(lines.size(), refused.size());
  for (size_t i = 0; i < refused.size(); ++i) {
    const nlohmann::json& record = refused[i].at("record");
    EXPECT_EQ(WrittenLine(record, record.at("time_unix_us")), lines[i])
        << "refused record " << i;
  }
}

TEST(RolloutGoldenTest, RecordsCarryTheGoldenFieldsInTheirOrder) {
  // ordered_json keeps the order of the file and of the written line.
  const nlohmann::ordered_json fields =
      nlohmann::ordered_json::parse(
          testing_util::ReadGoldenText("rollout_log.json"))
          .at("fields");
  for (const nlohmann::json& record : GoldenFormat().at("records")) {
    const std::string kind = record.at("kind").get<std::string>();
    std::vector<std::string> golden, written;
    for (const auto& field : fields.at(kind).items()) {
      golden.push_back(field.key());
    }
    const nlohmann::ordered_json line =
        nlohmann::ordered_json::parse(WrittenLine(record, 1));
    for (const auto& field : line.items()) written.push_back(field.key());
    EXPECT_EQ(written, golden) << kind;
  }
}

TEST(RolloutGoldenTest, ALogWritesTheGoldenLinesIntoAGoldenShard) {
  const std::string dir = FreshDirectory("golden");
  const nlohmann::json& records = GoldenFormat().at("records");
  absl::StatusOr<std::unique_ptr<RolloutLog>> log =
      RolloutLog::Open({dir, records[0].at("fingerprint").get<std::string>()});
  ASSERT_TRUE(log.ok()) << log.status();
  const int64_t before = absl::ToUnixMicros(absl::Now());
  std::vector<ActResult> results(records.size());
  for (size_t i = 0; i < records.size(); ++i) {
    if (records[i].at("kind") == "outcome") {
      ASSERT_TRUE(
          (*log)
              ->AppendOutcome(
                  records[i].at("tenant").get_ref<const std::string&>(),
                  records[i].at("episode_id").get_ref<const std::string&>(),
                  records[i].at("success").get<bool>())
              .ok());
    } else {
      ASSERT_TRUE(
          (*log)->AppendSteps({GoldenStep(records[i], &results[i])}).ok());
    }
  }
  (*log)->Flush();
  const int64_t after = absl::ToUnixMicros(absl::Now());
  const std::vector<std::string> shards = Shards(dir);
  ASSERT_EQ(shards.size(), 1u);
  EXPECT_TRUE(std::regex_match(
      shards[0],
      std::regex(GoldenFormat().at("shard_name").get<std::string>())))
      << shards[0];
  std::ifstream in(dir + "/" + shards[0], std::ios::binary);
  const std::string text((std::istreambuf_iterator<char>(in)),
                         std::istreambuf_iterator<char>());
  ASSERT_FALSE(text.empty());
  EXPECT_EQ(text.back(), '\n');
  std::vector<std::string> lines = absl::StrSplit(text, '\n');
  lines.pop_back();  // after the last '\n'
  ASSERT_EQ(lines.size(), records.size());
  for (size_t i = 0; i < records.size(); ++i) {
    // The line of record i at the time the log stamped it.
    const int64_t stamped =
        nlohmann::json::parse(lines[i]).at("time_unix_us").get<int64_t>();
    EXPECT_GE(stamped, before);
    EXPECT_LE(stamped, after);
    EXPECT_EQ(lines[i], WrittenLine(records[i], stamped)) << "record " << i;
  }
}

TEST(RolloutLogTest, ShardsRotateAfterRecordsPerShard) {
  const std::string dir = FreshDirectory("rotate");
  absl::StatusOr<std::unique_ptr<RolloutLog>> log =
      RolloutLog::Open({dir, "sha256:ab", /*records_per_shard=*/3});
  ASSERT_TRUE(log.ok()) << log.status();
  const ActResult result = SomeResult();
  const std::vector<RolloutStep> two(
      2, {"lab", "ep", 0, GcrfMode::kRouter, 0.f, &result});
  ASSERT_TRUE((*log)->AppendSteps(two).ok());
  ASSERT_TRUE((*log)->AppendOutcome("lab", "ep", false).ok());  // 3: full
  ASSERT_TRUE((*log)->AppendSteps(two).ok());                   // a new shard
  (*log)->Flush();

  const std::vector<std::string> shards = Shards(dir);
  ASSERT_EQ(shards.size(), 2u);
  const std::regex shard_name(
      GoldenFormat().at("shard_name").get<std::string>());
  for (const std::string& name : shards) {
    EXPECT_TRUE(std::regex_match(name, shard_name)) << name;
  }
  EXPECT_THAT(shards[0], HasSubstr("-000000.jsonl"));
  EXPECT_THAT(shards[1], HasSubstr("-000001.jsonl"));
  const std::vector<nlohmann::json> records = Records(dir);
  ASSERT_EQ(records.size(), 5u);
  EXPECT_EQ(records[2].at("kind"), "outcome");
  struct stat st;
  ASSERT_EQ(stat((dir + "/" + shards[0]).c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0640u);
}

TEST(RolloutLogTest, TwoLogsInOneDirectoryNeverShareAShard) {
  const std::string dir = FreshDirectory("shared");
  absl::StatusOr<std::unique_ptr<RolloutLog>> a =
      RolloutLog::Open({dir, "sha256:ab"});
  absl::StatusOr<std::unique_ptr<RolloutLog>> b =
      RolloutLog::Open({dir, "sha256:ab"});
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_NE((*a)->current_shard(), (*b)->current_shard());
  ASSERT_TRUE((*a)->AppendOutcome("lab", "ep-a", true).ok());
  ASSERT_TRUE((*b)->AppendOutcome("lab", "ep-b", false).ok());
  (*a)->Flush();
  (*b)->Flush();
  EXPECT_EQ(Shards(dir).size(), 2u);
  EXPECT_EQ(Records(dir).size(), 2u);
}

TEST(RolloutLogTest, ConcurrentAppendsNeverInterleaveLines) {
  const std::string dir = FreshDirectory("concurrent");
  absl::StatusOr<std::unique_ptr<RolloutLog>> log =
      RolloutLog::Open({dir, "sha256:ab", /*records_per_shard=*/50});
  ASSERT_TRUE(log.ok()) << log.status();
  const ActResult result = SomeResult();
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      const std::string id = "ep-" + std::to_string(t);
      for (int i = 0; i < 40; ++i) {
        const std::vector<RolloutStep> batch(
            3, {"lab", id, i, GcrfMode::kRouter, 0.f, &result});
        EXPECT_TRUE((*log)->AppendSteps(batch).ok());
        EXPECT_TRUE((*log)->AppendOutcome("lab", id, i % 2 == 0).ok());
      }
    });
  }
  for (std::thread& t : threads) t.join();
  (*log)->Flush();
  EXPECT_EQ(Records(dir).size(), 4u * 40u * 4u);  // every line parses
}

TEST(RolloutLogTest, DirectoryThatCannotBeMadeIsNamed) {
  const std::string file = FreshDirectory("file");
  std::ofstream(file) << "not a directory";
  absl::StatusOr<std::unique_ptr<RolloutLog>> log =
      RolloutLog::Open({file + "/logs", "sha256:ab"});
  ASSERT_FALSE(log.ok());
  EXPECT_THAT(std::string(log.status().message()),
              HasSubstr("--rollout_log_dir " + file + "/logs"));
}

// ---- bounds: shard size, directory size, queue, a failing disk ------------

int64_t DirectoryBytes(const std::string& dir) {
  int64_t total = 0;
  for (const std::string& shard : Shards(dir)) {
    struct stat st;
    if (stat((dir + "/" + shard).c_str(), &st) == 0) total += st.st_size;
  }
  return total;
}

RolloutLog::Options SmallLog(const std::string& dir) {
  RolloutLog::Options options;
  options.directory = dir;
  options.fingerprint = "sha256:ab";
  options.shard_max_bytes = RolloutLog::kMinShardBytes;
  options.directory_max_bytes = 2 * RolloutLog::kMinShardBytes;
  return options;
}

int64_t Dropped(const RolloutLog& log, RolloutLog::Drop why) {
  return log.stats().dropped_records[static_cast<int>(why)];
}

TEST(RolloutLogBoundsTest, ShardsEndBeforeShardMaxBytes) {
  const std::string dir = FreshDirectory("shard_bytes");
  RolloutLog::Options options = SmallLog(dir);
  options.directory_max_bytes = 100 * RolloutLog::kMinShardBytes;
  absl::StatusOr<std::unique_ptr<RolloutLog>> log = RolloutLog::Open(options);
  ASSERT_TRUE(log.ok()) << log.status();
  for (int i = 0; i < 200; ++i) {
    ASSERT_TRUE(
        (*log)->AppendOutcome("lab", "ep-" + std::to_string(i), true).ok());
  }
  (*log)->Flush();
  const std::vector<std::string> shards = Shards(dir);
  EXPECT_GT(shards.size(), 2u);
  for (const std::string& shard : shards) {
    struct stat st;
    ASSERT_EQ(stat((dir + "/" + shard).c_str(), &st), 0);
    EXPECT_LE(st.st_size, RolloutLog::kMinShardBytes) << shard;
  }
  EXPECT_EQ(Records(dir).size(), 200u);
  EXPECT_EQ((*log)->stats().outcome_records, 200);
}

TEST(RolloutLogBoundsTest, TheDirectoryIsTrimmedOldestFirstToMaxBytes) {
  const std::string dir = FreshDirectory("trim");
  ASSERT_EQ(mkdir(dir.c_str(), 0750), 0);
  // What an earlier run left: older than anything this log writes.
  const std::string old_shard =
      dir + "/rollouts-20000101T000000Z-1-000000.jsonl";
  std::ofstream(old_shard) << std::string(6000, 'x') << "\n";
  std::ofstream(dir + "/notes.txt") << std::string(9000, 'n');  // not a shard
  absl::StatusOr<std::unique_ptr<RolloutLog>> log =
      RolloutLog::Open(SmallLog(dir));
  ASSERT_TRUE(log.ok()) << log.status();
  struct stat st;
  EXPECT_NE(stat(old_shard.c_str(), &st), 0) << "the old shard was kept";
  EXPECT_EQ(stat((dir + "/notes.txt").c_str(), &st), 0);
  const int kOutcomes = 400;  // about 40 KB: ten times the bound
  for (int i = 0; i < kOutcomes; ++i) {
    ASSERT_TRUE(
        (*log)->AppendOutcome("lab", "ep-" + std::to_string(i), true).ok());
  }
  (*log)->Flush();
  EXPECT_LE(DirectoryBytes(dir), 2 * RolloutLog::kMinShardBytes);
  EXPECT_GT((*log)->stats().shards_removed, 2);
  // The newest records are the ones kept, the last one included.
  const std::vector<nlohmann::json> kept = Records(dir);
  ASSERT_FALSE(kept.empty());
  EXPECT_EQ(kept.back().at("episode_id"),
            "ep-" + std::to_string(kOutcomes - 1));
  EXPECT_EQ((*log)->stats().outcome_records, kOutcomes);  // written, then
                                                          // trimmed
}

TEST(RolloutLogBoundsTest, RecordsThatCannotFitTheBoundAreDroppedAndCounted) {
  const std::string dir = FreshDirectory("over_bound");
  RolloutLog::Options options = SmallLog(dir);
  options.directory_max_bytes = RolloutLog::kMinShardBytes;
  absl::StatusOr<std::unique_ptr<RolloutLog>> log = RolloutLog::Open(options);
  ASSERT_TRUE(log.ok()) << log.status();
  const ActResult result = SomeResult();
  // One batch of 40 step records is more than the whole directory may hold.
  const std::vector<RolloutStep> batch(
      40, {"lab", "ep", 0, GcrfMode::kRouter, 0.f, &result});
  ASSERT_TRUE((*log)->AppendSteps(batch).ok());  // queued
  ASSERT_TRUE((*log)->AppendOutcome("lab", "ep", true).ok());
  (*log)->Flush();
  EXPECT_EQ(Dropped(**log, RolloutLog::Drop::kOverBound), 40);
  EXPECT_EQ((*log)->stats().step_records, 0);
  EXPECT_EQ((*log)->stats().outcome_records, 1);
  const std::vector<nlohmann::json> records = Records(dir);
  ASSERT_EQ(records.size(), 1u);
  EXPECT_EQ(records[0].at("kind"), "outcome");
  EXPECT_LE(DirectoryBytes(dir), RolloutLog::kMinShardBytes);
}

TEST(RolloutLogBoundsTest, AFailingDiskLosesRecordsCountedAndKeepsWholeLines) {
  const std::string dir = FreshDirectory("failing");
  RolloutLog::Options options = SmallLog(dir);
  options.directory_max_bytes = 100 * RolloutLog::kMinShardBytes;
  std::atomic<bool> disk_full{false};
  // A full disk takes part of a write, then refuses the rest.
  options.write_fn = [&disk_full](int fd, const void* data, size_t size) {
    if (!disk_full) return ::write(fd, data, size);
    if (size > 10) return ::write(fd, data, 10);
    errno = ENOSPC;
    return ssize_t{-1};
  };
  absl::StatusOr<std::unique_ptr<RolloutLog>> log = RolloutLog::Open(options);
  ASSERT_TRUE(log.ok()) << log.status();
  ASSERT_TRUE((*log)->AppendOutcome("lab", "before", true).ok());
  (*log)->Flush();
  disk_full = true;
  for (int i = 0; i < 5; ++i) {
    ASSERT_TRUE((*log)->AppendOutcome("lab", "lost", false).ok());
  }
  (*log)->Flush();
  disk_full = false;
  ASSERT_TRUE((*log)->AppendOutcome("lab", "after", true).ok());
  (*log)->Flush();
  EXPECT_EQ(Dropped(**log, RolloutLog::Drop::kWriteFailed), 5);
  EXPECT_EQ((*log)->stats().write_errors, 5);
  EXPECT_EQ((*log)->stats().outcome_records, 2);
  const std::vector<nlohmann::json> records = Records(dir);  // all parse
  ASSERT_EQ(records.size(), 2u);
  EXPECT_EQ(records[0].at("episode_id"), "before");
  EXPECT_EQ(records[1].at("episode_id"), "after");
  EXPECT_EQ(Shards(dir).size(), 1u);  // no shard per failure
}

TEST(RolloutLogBoundsTest, AFullQueueDropsAppendsWithoutWaitingForTheDisk) {
  const std::string dir = FreshDirectory("queue");
  RolloutLog::Options options = SmallLog(dir);
  options.max_queued_records = 4;
  absl::Notification writing, disk_back;
  options.write_fn = [&](int fd, const void* data, size_t size) {
    if (!writing.HasBeenNotified()) writing.Notify();
    disk_back.WaitForNotification();  // a disk that hangs
    return ::write(fd, data, size);
  };
  absl::StatusOr<std::unique_ptr<RolloutLog>> log = RolloutLog::Open(options);
  ASSERT_TRUE(log.ok()) << log.status();
  ASSERT_TRUE((*log)->AppendOutcome("lab", "first", true).ok());
  writing.WaitForNotification();  // the writer holds "first", stuck
  for (int i = 0; i < 4; ++i) {
    ASSERT_TRUE((*log)->AppendOutcome("lab", "queued", true).ok()) << i;
  }
  const absl::Status full = (*log)->AppendOutcome("lab", "dropped", true);
  EXPECT_EQ(full.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(std::string(full.message()),
              HasSubstr("--rollout_log_max_queued_records"));
  EXPECT_EQ(Dropped(**log, RolloutLog::Drop::kQueueFull), 1);
  disk_back.Notify();
  (*log)->Flush();
  EXPECT_EQ((*log)->stats().outcome_records, 5);
  EXPECT_EQ(Records(dir).size(), 5u);
}

TEST(RolloutLogBoundsTest, AShardRemovedUnderTheWriterIsReplaced) {
  const std::string dir = FreshDirectory("removed");
  absl::StatusOr<std::unique_ptr<RolloutLog>> log =
      RolloutLog::Open(SmallLog(dir));
  ASSERT_TRUE(log.ok()) << log.status();
  ASSERT_TRUE((*log)->AppendOutcome("lab", "gone", true).ok());
  (*log)->Flush();
  const std::string first = (*log)->current_shard();
  ASSERT_EQ(std::remove(first.c_str()), 0);  // another writer's trimming
  ASSERT_TRUE((*log)->AppendOutcome("lab", "kept", true).ok());
  (*log)->Flush();
  EXPECT_NE((*log)->current_shard(), first);
  const std::vector<nlohmann::json> records = Records(dir);
  ASSERT_EQ(records.size(), 1u);
  EXPECT_EQ(records[0].at("episode_id"), "kept");
}

TEST(RolloutLogBoundsTest, BoundsOutOfRangeAreRefusedNamingTheFlag) {
  RolloutLog::Options options = SmallLog(FreshDirectory("flags"));
  options.shard_max_bytes = 100;
  EXPECT_THAT(std::string(RolloutLog::Open(options).status().message()),
              HasSubstr("--rollout_log_shard_bytes must be >= 4096, got 100"));
  options = SmallLog(FreshDirectory("flags"));
  options.directory_max_bytes = options.shard_max_bytes - 1;
  EXPECT_THAT(std::string(RolloutLog::Open(options).status().message()),
              HasSubstr("--rollout_log_max_bytes must be >= "
                        "--rollout_log_shard_bytes (4096), got 4095"));
  options = SmallLog(FreshDirectory("flags"));
  options.max_queued_records = 0;
  EXPECT_THAT(std::string(RolloutLog::Open(options).status().message()),
              HasSubstr("--rollout_log_max_queued_records must be >= 1"));
}

// ---- through the served PolicyService -------------------------------------

class RolloutServingTest : public ::testing::Test {
 protected:
  std::unique_ptr<PolicyServer> Start(const std::string& dir, float sigma) {
    PolicyServer::Options options;
    options.transport.listen_address = "127.0.0.1:0";
    options.rollout.directory = dir;
    options.rollout.latent_sigma = sigma;
    std::unique_ptr<PolicyServer> server =
        testing_util::StartFakeServer(options, &model_);
    if (server != nullptr) {
      stub_ = v1::PolicyService::NewStub(
          grpc::CreateChannel("127.0.0.1:" + std::to_string(server->port()),
                              grpc::InsecureChannelCredentials()));
    }
    return server;
  }

  grpc::Status Report(const std::string& episode_id, bool success) {
    grpc::ClientContext context;
    v1::ReportOutcomeRequest request;
    request.set_episode_id(episode_id);
    request.set_success(success);
    v1::ReportOutcomeResponse response;
    return stub_->ReportOutcome(&context, request, &response);
  }

  FakePolicyModel* model_ = nullptr;
  std::unique_ptr<v1::PolicyService::Stub> stub_;
};

TEST_F(RolloutServingTest, EveryComputedRequestAndOutcomeIsLogged) {
  const std::string dir = FreshDirectory("serving");
  auto server = Start(dir, /*sigma=*/0.5f);
  ASSERT_NE(server, nullptr);
  // The fake model shows the sigma it was given in its answer's latent.
  model_->set_answer_rule([](const ActInput& in, ActResult& r) {
    r.gcrf_context.assign(96, 0.5f);
    r.mu.assign(4, 0.f);
    r.latent.assign(4, in.options.latent_sigma);
  });
  v1::ActRequest request = testing_util::MakeSyntheticRequest("ep-log", 1);
  std::vector<v1::ActResponse> responses(3);
  for (int step = 0; step < 3; ++step) {
    grpc::Status status =
        testing_util::CallAct(*stub_, request, &responses[step], 5000);
    ASSERT_TRUE(status.ok()) << status.error_message();
    *request.mutable_state() = responses[step].next_state();
  }
  v1::ActRequest invalid = request;
  invalid.mutable_observation()->clear_state();
  v1::ActResponse ignored;
  ASSERT_FALSE(testing_util::CallAct(*stub_, invalid, &ignored, 5000).ok());
  ASSERT_TRUE(Report("ep-log", true).ok());
  // The log's writer thread writes them: wait for its count (a hang guard
  // only bounds the wait).
  const absl::Time give_up = absl::Now() + absl::Seconds(60);
  while (server->MetricsText().find(
             "gcvla_rollout_records_total{kind=\"outcome\"} 1") ==
             std::string::npos &&
         absl::Now() < give_up) {
    absl::SleepFor(absl::Milliseconds(1));  // a poll, not a timed wait
  }

  const std::vector<nlohmann::json> records = Records(dir);
  ASSERT_EQ(records.size(), 4u);  // the refused request computed nothing
  for (int step = 0; step < 3; ++step) {
    const nlohmann::json& r = records[step];
    EXPECT_EQ(r.at("kind"), "step");
    EXPECT_EQ(r.at("tenant"), "default");  // no token file
    EXPECT_EQ(r.at("episode_id"), "ep-log");
    EXPECT_EQ(r.at("step"), step);
    EXPECT_EQ(r.at("fingerprint"), testing_util::kFingerprint);
    EXPECT_EQ(r.at("sigma").get<float>(), 0.5f);
    EXPECT_EQ(r.at("latent")[0].get<float>(), 0.5f);
    EXPECT_EQ(r.at("context").size(), 96u);
    EXPECT_EQ(r.at("router_probability").get<float>(),
              responses[step].gcrf().router_probability());
    EXPECT_EQ(r.at("intervened"), responses[step].gcrf().intervened());
  }
  EXPECT_EQ(records[3].at("kind"), "outcome");
  EXPECT_EQ(records[3].at("tenant"), "default");
  EXPECT_EQ(records[3].at("success"), true);
  const std::string metrics = server->MetricsText();
  EXPECT_THAT(metrics,
              HasSubstr("gcvla_rollout_records_total{kind=\"step\"} 3"));
  EXPECT_THAT(metrics,
              HasSubstr("gcvla_rollout_records_total{kind=\"outcome\"} 1"));
  EXPECT_THAT(metrics, HasSubstr("gcvla_rollout_write_errors_total 0"));
  EXPECT_THAT(metrics, HasSubstr("gcvla_rollout_records_dropped_total{reason="
                                 "\"queue_full\"} 0"));
}

TEST_F(RolloutServingTest, AFullDiskLosesRecordsCountedButNoRequest) {
  const std::string dir = FreshDirectory("full_disk");
  PolicyServer::Options options;
  options.transport.listen_address = "127.0.0.1:0";
  options.rollout.directory = dir;
  options.rollout.write_fn = [](int, const void*, size_t) {
    errno = ENOSPC;
    return ssize_t{-1};
  };
  std::unique_ptr<PolicyServer> server =
      testing_util::StartFakeServer(options, &model_);
  ASSERT_NE(server, nullptr);
  stub_ = v1::PolicyService::NewStub(
      grpc::CreateChannel("127.0.0.1:" + std::to_string(server->port()),
                          grpc::InsecureChannelCredentials()));
  v1::ActRequest request = testing_util::MakeSyntheticRequest("ep-full", 1);
  for (int step = 0; step < 3; ++step) {
    v1::ActResponse response;
    const grpc::Status status =
        testing_util::CallAct(*stub_, request, &response, 5000);
    ASSERT_TRUE(status.ok()) << status.error_message();
    *request.mutable_state() = response.next_state();
  }
  ASSERT_TRUE(Report("ep-full", true).ok());  // queued; lost on the disk
  const std::string lost =
      "gcvla_rollout_records_dropped_total{reason=\"write_failed\"} 4";
  const absl::Time give_up = absl::Now() + absl::Seconds(60);
  while (server->MetricsText().find(lost) == std::string::npos &&
         absl::Now() < give_up) {
    absl::SleepFor(absl::Milliseconds(1));  // a poll, not a timed wait
  }
  const std::string metrics = server->MetricsText();
  EXPECT_THAT(metrics, HasSubstr(lost));
  EXPECT_THAT(metrics, HasSubstr("gcvla_rollout_write_errors_total 4"));
  EXPECT_THAT(metrics,
              HasSubstr("gcvla_rollout_records_total{kind=\"step\"} 0"));
  EXPECT_TRUE(Records(dir).empty());
}

TEST_F(RolloutServingTest, ReportOutcomeNamesWhatIsWrong) {
  auto server = Start("", 0.f);
  ASSERT_NE(server, nullptr);
  grpc::Status status = Report("ep", true);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(status.error_message(), HasSubstr("--rollout_log_dir"));

  auto logging = Start(FreshDirectory("bad_id"), 0.f);
  ASSERT_NE(logging, nullptr);
  status = Report("", true);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(status.error_message(), HasSubstr("episode_id: must be 1..128"));
  status = Report(std::string(129, 'x'), false);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
}

TEST(RolloutOptionsTest, SigmaNeedsALogAndMustBeFiniteAndNonNegative) {
  PolicyServer::Options options;
  options.transport.listen_address = "127.0.0.1:0";
  options.rollout.latent_sigma = 0.1f;
  absl::StatusOr<std::unique_ptr<PolicyServer>> server =
      PolicyServer::Start(options, testing_util::MakeFakeModel());
  ASSERT_FALSE(server.ok());
  EXPECT_THAT(std::string(server.status().message()),
              HasSubstr("needs --rollout_log_dir"));
  options.rollout.directory = FreshDirectory("sigma");
  for (float sigma : {-1.f, std::nanf("")}) {
    options.rollout.latent_sigma = sigma;
    server = PolicyServer::Start(options, testing_util::MakeFakeModel());
    ASSERT_FALSE(server.ok()) << sigma;
    EXPECT_THAT(std::string(server.status().message()),
                HasSubstr("--rollout_sigma must be finite and >= 0"));
  }
}

}  // namespace
}  // namespace gcvla

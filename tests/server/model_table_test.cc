// ModelTable, ModelRouter and ModelMetricsPublisher over a hand-built table
// of FakePolicyModel versions (no repository, no lifecycle, no server):
// which version a request routes to, the errors of episodes whose version
// is gone, that routing marks nothing used, that a version taken out
// leaves the listing and /metrics in one step, and the per-model gauges.
#include "server/model_table.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <memory>
#include <string>

#include "metrics/registry.h"
#include "metrics/text_format.h"
#include "server/episode_state_codec.h"
#include "server/model_metrics_publisher.h"
#include "server/model_router.h"
#include "tests/server/server_test_util.h"
#include "tests/testing/fake_policy_model.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;
using testing_util::FakePolicyModel;

std::string Fingerprint(char c) { return "sha256:" + std::string(64, c); }

class ModelTableTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<ActScheduler>> scheduler =
        ActScheduler::Create(ActScheduler::Options{});
    ASSERT_TRUE(scheduler.ok()) << scheduler.status();
    scheduler_ = *std::move(scheduler);
  }
  void TearDown() override {
    // The versions' queues go before the scheduler.
    table_.reset();
    scheduler_.reset();
  }

  // Puts version `version` of `name` in the table, loaded, in `state`.
  std::shared_ptr<ServedVersion> Put(const std::string& name, int64_t version,
                                     char fingerprint,
                                     v1::ModelVersionState state) {
    ServedVersion::Options options;
    options.scheduler = scheduler_.get();
    options.runner.series = metrics_.ForModel(name);
    absl::StatusOr<std::unique_ptr<ServedVersion>> created =
        ServedVersion::Create(
            name, version,
            std::make_unique<FakePolicyModel>(testing_util::TinyConfig(),
                                              Fingerprint(fingerprint)),
            options);
    EXPECT_TRUE(created.ok()) << created.status();
    std::shared_ptr<ServedVersion> served = *std::move(created);
    absl::MutexLock lock(&table_->mu());
    ModelTable::VersionEntry& v = table_->Entry(name).versions[version];
    v.served = served;
    v.state = state;
    return served;
  }
  // Takes version `version` of `name` out, as an unload does.
  void TakeOut(const std::string& name, int64_t version) {
    std::shared_ptr<ServedVersion> served;
    {
      absl::MutexLock lock(&table_->mu());
      auto& versions = table_->mutable_models().at(name).versions;
      auto it = versions.find(version);
      served = table_->TakeOut(name, it);
    }
    served.reset();
  }
  std::string Scrape() { return metrics::FormatText(registry_.Collect()); }

  // A well-formed state naming `fingerprint` (not verified by routing).
  std::string StateBlob(char fingerprint) {
    return EpisodeStateCodec(Fingerprint(fingerprint), 0)
        .Encode(FlowHistory{}, "ep");
  }

  metrics::Registry registry_;
  ServerMetrics metrics_{&registry_, "test"};
  std::unique_ptr<ActScheduler> scheduler_;
  std::unique_ptr<ModelTable> table_ =
      std::make_unique<ModelTable>("", &metrics_);
  ModelRouter router_{table_.get(), 64};
  ModelMetricsPublisher publisher_{table_.get(), &metrics_};
};

TEST_F(ModelTableTest, ANewEpisodeGetsTheNewestServingVersion) {
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_SERVING);
  Put("m", 2, 'b', v1::MODEL_VERSION_STATE_SERVING);
  Put("m", 3, 'c', v1::MODEL_VERSION_STATE_RETIRED);
  absl::StatusOr<ModelRouter::Routing> routed =
      router_.Route(v1::ModelSpec(), ParsedEpisodeState(), "ep");
  ASSERT_TRUE(routed.ok()) << routed.status();
  EXPECT_EQ(routed->version->version(), 2);
  EXPECT_TRUE(routed->state_gone.ok());
  v1::ModelSpec first;
  first.set_version(1);
  routed = router_.Route(first, ParsedEpisodeState(), "ep");
  ASSERT_TRUE(routed.ok()) << routed.status();
  EXPECT_EQ(routed->version->version(), 1);
  // A retired version takes no new episodes, even when named.
  v1::ModelSpec retired;
  retired.set_version(3);
  routed = router_.Route(retired, ParsedEpisodeState(), "ep");
  EXPECT_EQ(routed.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(routed.status().message(), HasSubstr("takes no new episodes"));
  absl::StatusOr<v1::ModelInfo> info = router_.Info(v1::ModelSpec());
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->fingerprint(), Fingerprint('b'));
}

TEST_F(ModelTableTest, AnEpisodeStaysOnItsRetiredVersionUntouched) {
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_RETIRED);
  std::shared_ptr<ServedVersion> retired = table_->Loaded().front();
  const absl::Time never_used = retired->last_request();
  Put("m", 2, 'b', v1::MODEL_VERSION_STATE_SERVING);
  const std::string blob = StateBlob('a');
  const ParsedEpisodeState state = EpisodeStateCodec::Parse(blob);
  ASSERT_TRUE(state.status().ok()) << state.status();
  absl::StatusOr<ModelRouter::Routing> routed =
      router_.Route(v1::ModelSpec(), state, "ep");
  ASSERT_TRUE(routed.ok()) << routed.status();
  EXPECT_EQ(routed->version, retired);
  EXPECT_TRUE(routed->state_gone.ok());
  // Routing by what an unverified state names marks nothing used.
  EXPECT_EQ(retired->last_request(), never_used);
  v1::ModelSpec other;
  other.set_version(2);
  routed = router_.Route(other, state, "ep");
  EXPECT_EQ(routed.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(routed.status().message(),
              HasSubstr("an episode stays on the version it started on"));
}

TEST_F(ModelTableTest, AnEpisodeOfAnUnloadedVersionIsToldWhatServesNow) {
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_RETIRED);
  Put("m", 2, 'b', v1::MODEL_VERSION_STATE_SERVING);
  TakeOut("m", 1);
  const std::string blob = StateBlob('a');
  absl::StatusOr<ModelRouter::Routing> routed =
      router_.Route(v1::ModelSpec(), EpisodeStateCodec::Parse(blob), "ep");
  ASSERT_TRUE(routed.ok()) << routed.status();
  // The serving version verifies the state first (forged beats gone).
  EXPECT_EQ(routed->version->version(), 2);
  EXPECT_EQ(routed->state_gone.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(routed->state_gone.message(),
              HasSubstr("version 1 of model m (" + Fingerprint('a') +
                        "), since unloaded"));
  EXPECT_THAT(routed->state_gone.message(),
              HasSubstr("serves version 2 (" + Fingerprint('b') + ")"));
}

TEST_F(ModelTableTest, WithoutAServingVersionAGoneStateFailsAtOnce) {
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_RETIRED);
  const std::string blob = StateBlob('z');
  absl::StatusOr<ModelRouter::Routing> routed =
      router_.Route(v1::ModelSpec(), EpisodeStateCodec::Parse(blob), "ep");
  EXPECT_EQ(routed.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(routed.status().message(), HasSubstr("has no serving version"));
  routed = router_.Route(v1::ModelSpec(), ParsedEpisodeState(), "ep");
  EXPECT_EQ(routed.status().code(), absl::StatusCode::kUnavailable);
}

TEST_F(ModelTableTest, BadSpecsAndIdsNameTheirField) {
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_SERVING);
  Put("n", 1, 'b', v1::MODEL_VERSION_STATE_SERVING);
  EXPECT_THAT(router_.Route(v1::ModelSpec(), ParsedEpisodeState(), "")
                  .status()
                  .message(),
              HasSubstr("episode_id: must be 1..64 bytes, got 0"));
  EXPECT_THAT(
      router_.Route(v1::ModelSpec(), ParsedEpisodeState(), std::string(65, 'e'))
          .status()
          .message(),
      HasSubstr("episode_id: must be 1..64 bytes, got 65"));
  // Two models and no default: a request must name one.
  absl::Status s =
      router_.Route(v1::ModelSpec(), ParsedEpisodeState(), "ep").status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("model.name: required"));
  v1::ModelSpec spec;
  spec.set_name("x");
  s = router_.Route(spec, ParsedEpisodeState(), "ep").status();
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.message(), HasSubstr("it serves m, n"));
  spec.set_name("n");
  spec.set_version(-1);
  s = router_.Route(spec, ParsedEpisodeState(), "ep").status();
  EXPECT_THAT(s.message(), HasSubstr("model.version: must be >= 0"));
  spec.set_version(7);
  s = router_.Info(spec).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.message(), HasSubstr("model n has no version 7 loaded"));
  spec.set_version(0);
  absl::StatusOr<ModelRouter::Routing> routed =
      router_.Route(spec, ParsedEpisodeState(), "ep");
  ASSERT_TRUE(routed.ok()) << routed.status();
  EXPECT_EQ(routed->version->fingerprint(), Fingerprint('b'));
}

TEST_F(ModelTableTest, TakeOutLeavesTheListingAndMetricsInOneStep) {
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_RETIRED);
  Put("m", 2, 'b', v1::MODEL_VERSION_STATE_SERVING);
  metrics_.AddModelVersion("m", 1, Fingerprint('a'), "tiny", "fp32");
  ASSERT_THAT(Scrape(), HasSubstr(Fingerprint('a')));
  v1::ListModelsResponse list = table_->List();
  ASSERT_EQ(list.models_size(), 1);
  ASSERT_EQ(list.models(0).versions_size(), 2);
  EXPECT_TRUE(list.models(0).default_model());
  EXPECT_FALSE(list.models(0).versions(0).default_version());
  EXPECT_TRUE(list.models(0).versions(1).default_version());
  TakeOut("m", 1);
  list = table_->List();
  ASSERT_EQ(list.models(0).versions_size(), 1);
  EXPECT_EQ(list.models(0).versions(0).version(), 2);
  EXPECT_THAT(Scrape(), Not(HasSubstr(Fingerprint('a'))));
  EXPECT_EQ(table_->Loaded().size(), 1u);
}

TEST_F(ModelTableTest, TheDefaultModelIsTheOptionElseTheOnlyOne) {
  {
    absl::ReaderMutexLock lock(&table_->mu());
    EXPECT_EQ(table_->DefaultModel(), "");
  }
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_SERVING);
  {
    absl::ReaderMutexLock lock(&table_->mu());
    EXPECT_EQ(table_->DefaultModel(), "m");
  }
  Put("n", 1, 'b', v1::MODEL_VERSION_STATE_SERVING);
  {
    absl::ReaderMutexLock lock(&table_->mu());
    EXPECT_EQ(table_->DefaultModel(), "");
  }
  ModelTable named("n", &metrics_);
  absl::ReaderMutexLock lock(&named.mu());
  EXPECT_EQ(named.DefaultModel(), "n");
}

TEST_F(ModelTableTest, PublishMetricsCountsEachModelsVersionsByState) {
  Put("m", 1, 'a', v1::MODEL_VERSION_STATE_RETIRED);
  Put("m", 2, 'b', v1::MODEL_VERSION_STATE_SERVING);
  Put("m", 3, 'c', v1::MODEL_VERSION_STATE_SERVING);
  Put("n", 1, 'd', v1::MODEL_VERSION_STATE_SERVING);
  {
    absl::MutexLock lock(&table_->mu());
    table_->SetState("n", 2, v1::MODEL_VERSION_STATE_FAILED, "broken");
  }
  publisher_.PublishMetrics();
  const std::string text = Scrape();
  EXPECT_THAT(
      text, HasSubstr("gcvla_model_versions{model=\"m\",state=\"serving\"} 2"));
  EXPECT_THAT(
      text, HasSubstr("gcvla_model_versions{model=\"m\",state=\"retired\"} 1"));
  EXPECT_THAT(
      text, HasSubstr("gcvla_model_versions{model=\"m\",state=\"failed\"} 0"));
  EXPECT_THAT(
      text, HasSubstr("gcvla_model_versions{model=\"n\",state=\"failed\"} 1"));
  EXPECT_THAT(
      text, HasSubstr("gcvla_model_versions{model=\"n\",state=\"serving\"} 1"));
  // Nothing queued, nothing in flight, nothing unloaded yet.
  EXPECT_EQ(publisher_.queue_depth(), 0u);
  EXPECT_EQ(publisher_.oldest_in_flight_batch_start(), absl::InfiniteFuture());
  EXPECT_EQ(publisher_.scheduler_stats().accepted, 0);
}

}  // namespace
}  // namespace gcvla

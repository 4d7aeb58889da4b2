// Real-time chunking through the gcvla_client binary against a gcvla_server
// child process (embedded tiny package): an RTC episode's first step runs
// unguided (rtc.applied false) and the next are guided with the s, d and
// beta asked; every bad input of issue 26 comes back from the server as
// INVALID_ARGUMENT naming the options.rtc field and quoting the value (an
// unknown mode number, which no flag can spell, through the C++ client
// library to the same binary); flags the wire cannot carry are refused by
// the client itself, naming the flag.
#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/policy_client.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/testing/real_server_calls.h"
#include "tests/testing/server_process.h"

namespace gcvla::client {
namespace {

using ::testing::HasSubstr;
using testing_util::ServerProcess;

struct ClientRun {
  int exit_code = -1;
  std::string out;
  std::string err;
};

std::string ReadAll(const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// Runs gcvla_client with `args` and waits for it to exit.
ClientRun RunClient(const std::vector<std::string>& args) {
  static int runs = 0;
  const std::string base =
      absl::StrCat(::testing::TempDir(), "/rtc_client.", getpid(), ".", runs++);
  const std::string out_path = base + ".out", err_path = base + ".err";
  std::vector<std::string> argv_strings = {GCVLA_CLIENT_BINARY};
  argv_strings.insert(argv_strings.end(), args.begin(), args.end());
  const pid_t pid = fork();
  if (pid == 0) {
    dup2(open(out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600),
         STDOUT_FILENO);
    dup2(open(err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600),
         STDERR_FILENO);
    std::vector<char*> argv;
    for (std::string& arg : argv_strings) argv.push_back(arg.data());
    argv.push_back(nullptr);
    execv(GCVLA_CLIENT_BINARY, argv.data());
    _exit(127);
  }
  ClientRun run;
  int status = 0;
  if (pid > 0 && waitpid(pid, &status, 0) == pid && WIFEXITED(status)) {
    run.exit_code = WEXITSTATUS(status);
  }
  run.out = ReadAll(out_path);
  run.err = ReadAll(err_path);
  return run;
}

std::vector<std::string> ClientArgs(const ServerProcess& server,
                                    std::vector<std::string> extra) {
  std::vector<std::string> args = {"--address=" + server.address(),
                                   "--wait_for_serving_ms=60000",
                                   "--episode_id=rtc-process"};
  args.insert(args.end(), extra.begin(), extra.end());
  return args;
}

std::vector<nlohmann::json> JsonLines(const std::string& text) {
  std::vector<nlohmann::json> lines;
  for (absl::string_view line : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
    lines.push_back(nlohmann::json::parse(line));
  }
  return lines;
}

class RtcProcessTest : public ::testing::Test {
 protected:
  ServerProcess server_{GCVLA_SERVER_BINARY, {"--intra_op_threads=1"}};
};

TEST_F(RtcProcessTest, FirstStepIsNotAppliedAndLaterStepsAreGuided) {
  ASSERT_TRUE(server_.started());
  const ClientRun run = RunClient(
      ClientArgs(server_, {"--steps=3", "--json", "--rtc_mode=guided",
                           "--rtc_executed_steps=5", "--rtc_delay_steps=2"}));

  ASSERT_EQ(run.exit_code, 0) << run.err;
  const std::vector<nlohmann::json> steps = JsonLines(run.out);
  ASSERT_EQ(steps.size(), 3u) << run.out;
  const nlohmann::json& first = steps[0].at("rtc");
  EXPECT_EQ(first.at("applied"), false);
  EXPECT_EQ(first.at("executed_steps"), 0);
  EXPECT_EQ(first.at("delay_steps"), 0);
  EXPECT_EQ(first.at("guidance_weight_max"), 0);
  for (int i = 1; i < 3; ++i) {
    const nlohmann::json& rtc = steps[i].at("rtc");
    EXPECT_EQ(steps[i].at("step"), i);
    EXPECT_EQ(rtc.at("applied"), true) << i;
    EXPECT_EQ(rtc.at("executed_steps"), 5) << i;
    EXPECT_EQ(rtc.at("delay_steps"), 2) << i;
    // beta = 0 asks for the package's; tiny's config has no rtc section: 10.
    EXPECT_EQ(rtc.at("guidance_weight_max"), 10) << i;
    EXPECT_GE(rtc.at("prefix_max_abs_error").get<double>(), 0) << i;
    EXPECT_GE(rtc.at("overlap_rms_error").get<double>(), 0) << i;
  }
}

TEST_F(RtcProcessTest, SummaryOverTheStreamShowsTheRtcLineAndBeta) {
  ASSERT_TRUE(server_.started());
  const ClientRun run = RunClient(
      ClientArgs(server_, {"--steps=2", "--stream", "--rtc_mode=guided_hard",
                           "--rtc_executed_steps=4", "--rtc_delay_steps=3",
                           "--rtc_max_guidance_weight=2.5"}));

  ASSERT_EQ(run.exit_code, 0) << run.err;
  const std::vector<std::string> lines =
      absl::StrSplit(run.out, '\n', absl::SkipEmpty());
  ASSERT_EQ(lines.size(), 6u) << run.out;  // three lines per step
  EXPECT_THAT(lines[1], HasSubstr("  rtc guided_hard applied=no s=0 d=0 "));
  EXPECT_THAT(lines[4], HasSubstr("  rtc guided_hard applied=yes s=4 d=3 "));
  EXPECT_THAT(lines[4], HasSubstr(" w_max=2.50"));
}

// Each bad input of issue 26 (s > H, d > s, d > H - s, beta negative or not
// finite), over Act and over the stream: the server's refusal, its field
// and its value reach the user.
TEST_F(RtcProcessTest, BadRtcValuesAreRefusedByTheServerNamingTheField) {
  ASSERT_TRUE(server_.started());
  struct Case {
    std::vector<std::string> flags;
    std::string error;
  };
  const std::vector<Case> cases = {
      {{"--rtc_executed_steps=11"},
       "INVALID_ARGUMENT: options.rtc.executed_steps: 11 is outside [0, 10] "
       "(the action horizon H = 10)"},
      {{"--rtc_executed_steps=2", "--rtc_delay_steps=3"},
       "INVALID_ARGUMENT: options.rtc.delay_steps: 3 is more than "
       "executed_steps = 2 (the delay d must satisfy d <= s)"},
      {{"--rtc_executed_steps=7", "--rtc_delay_steps=4"},
       "INVALID_ARGUMENT: options.rtc.delay_steps: 4 is more than H - "
       "executed_steps = 3 (H = 10; d <= H - s)"},
      {{"--rtc_executed_steps=4", "--rtc_max_guidance_weight=-0.5"},
       "INVALID_ARGUMENT: options.rtc.max_guidance_weight: -0.5 must be "
       "finite and >= 0 (0: the package default 10)"},
      {{"--rtc_executed_steps=4", "--rtc_max_guidance_weight=nan"},
       "INVALID_ARGUMENT: options.rtc.max_guidance_weight: nan must be "
       "finite"},
      {{"--rtc_executed_steps=4", "--rtc_max_guidance_weight=inf"},
       "INVALID_ARGUMENT: options.rtc.max_guidance_weight: inf must be "
       "finite"},
  };
  for (const char* transport : {"--stream=false", "--stream=true"}) {
    for (const Case& c : cases) {
      std::vector<std::string> flags = {transport, "--rtc_mode=guided"};
      flags.insert(flags.end(), c.flags.begin(), c.flags.end());
      const ClientRun run = RunClient(ClientArgs(server_, flags));
      const std::string label = absl::StrCat(transport, " ", c.flags.back());
      EXPECT_EQ(run.exit_code, 1) << label;
      EXPECT_THAT(run.err, HasSubstr(c.error)) << label;
      EXPECT_EQ(run.out, "") << label;  // refused at the first step
    }
  }
}

TEST_F(RtcProcessTest, PrefixOnAPackageNotTrainedForItNamesThePackage) {
  ASSERT_TRUE(server_.started());
  const ClientRun run = RunClient(ClientArgs(
      server_,
      {"--rtc_mode=prefix", "--rtc_executed_steps=4", "--rtc_delay_steps=2"}));

  EXPECT_EQ(run.exit_code, 1);
  EXPECT_THAT(run.err,
              HasSubstr("FAILED_PRECONDITION: options.rtc.mode: prefix "
                        "(training-time RTC) needs a package trained for it, "
                        "and package \"tiny\""));
}

// No flag spells a mode number the proto lacks; the C++ client library
// sends one to the same binary.
TEST_F(RtcProcessTest, UnknownModeNumberIsRefusedNamingTheField) {
  ASSERT_TRUE(server_.started());
  PolicyClient::Options options;
  options.address = server_.address();
  absl::StatusOr<std::unique_ptr<PolicyClient>> client =
      PolicyClient::Create(options);
  ASSERT_TRUE(client.ok()) << client.status();
  ASSERT_TRUE((*client)->WaitForServing(absl::Seconds(60)).ok());
  absl::StatusOr<v1::ModelInfo> info = (*client)->GetModelInfo();
  ASSERT_TRUE(info.ok()) << info.status();
  v1::ActRequest request =
      testing_util::MinimalActRequest(*info, "rtc-unknown-mode");
  request.mutable_options()->mutable_rtc()->set_mode(
      static_cast<v1::RtcMode>(9));

  const absl::StatusOr<v1::ActResponse> response = (*client)->Act(request);

  EXPECT_EQ(response.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(response.status().message(),
              HasSubstr("options.rtc.mode: unknown enum value 9"));
}

// Refused before any connection is tried: nothing listens on the address.
TEST(RtcClientFlagsTest, FlagsTheWireCannotCarryAreRefusedNamingTheFlag) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"--rtc_mode=bogus",
       "INVALID_ARGUMENT: --rtc_mode: unknown value \"bogus\"; expected one "
       "of off, guided, guided_hard, prefix"},
      {"--rtc_executed_steps=-1",
       "INVALID_ARGUMENT: --rtc_executed_steps=-1: must be in [0, "
       "4294967295]"},
      {"--rtc_delay_steps=-2",
       "INVALID_ARGUMENT: --rtc_delay_steps=-2: must be in [0, 4294967295]"},
      {"--rtc_max_guidance_weight=1e40",
       "INVALID_ARGUMENT: --rtc_max_guidance_weight=1e+40: beyond float "
       "range"},
  };
  for (const auto& [flag, error] : cases) {
    const ClientRun run = RunClient({"--address=127.0.0.1:1", flag});
    EXPECT_EQ(run.exit_code, 1) << flag;
    EXPECT_THAT(run.err, HasSubstr(error)) << flag;
  }
}

}  // namespace
}  // namespace gcvla::client

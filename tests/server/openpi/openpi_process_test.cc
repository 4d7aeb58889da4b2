// The gcvla_server binary with --openpi_listen: ServerProcess learns the
// port from the start-up line, a LIBERO-mapped episode is answered over the
// websocket, SIGTERM closes the websocket with 1001 and exits 0; a missing
// --openpi_mapping fails start-up naming the flag.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>

#include <cmath>
#include <fstream>
#include <iterator>
#include <string>

#include "tests/server/openpi/msgpack_builder.h"
#include "tests/server/openpi/ws_test_client.h"
#include "tests/testing/server_process.h"

namespace gcvla::openpi {
namespace {

using testing::Decode;
using testing::WsClient;

int PortOf(const std::string& address) {
  return std::stoi(address.substr(address.rfind(':') + 1));
}

TEST(OpenpiProcessTest, AnEpisodeOverTheWebsocketThenSigterm) {
  testing_util::ServerProcess server(
      GCVLA_SERVER_BINARY,
      {"--openpi_listen", "127.0.0.1:0", "--openpi_mapping",
       std::string(GCVLA_SOURCE_DIR) + "/deploy/openpi/libero.json"});
  ASSERT_FALSE(server.address().empty());
  ASSERT_FALSE(server.openpi_address().empty());
  WsClient client(PortOf(server.openpi_address()));
  ASSERT_TRUE(client.connected());
  EXPECT_EQ(Decode(client.Receive()).str("mapping"), "libero");
  for (int k = 0; k < 3; ++k) {
    client.Send(testing::Pack(testing::LiberoObservation(224, 224)));
    bool binary = false;
    const testing::Answer answer = Decode(client.Receive(&binary));
    ASSERT_TRUE(binary) << answer.bytes;
    EXPECT_EQ(answer.at("step")->via.u64, uint64_t(k));
    const NdArrayView actions = answer.actions();
    EXPECT_EQ(actions.shape, (std::vector<int64_t>{10, 7}));
    for (int64_t i = 0; i < actions.num_items(); ++i) {
      ASSERT_TRUE(std::isfinite(actions.Item(i)));
    }
  }
  ASSERT_EQ(kill(server.pid(), SIGTERM), 0);
  testing::beast::error_code ec;
  client.Receive(nullptr, &ec);
  EXPECT_EQ(ec, testing::websocket::error::closed);
  EXPECT_EQ(client.reason().code, testing::websocket::close_code::going_away);
  const int status = server.SignalAndWait(0);  // signal 0: only waits
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
}

TEST(OpenpiProcessTest, WithoutAMappingStartUpFailsNamingTheFlag) {
  const std::string log = ::testing::TempDir() + "/openpi_no_mapping.log";
  testing_util::ServerProcess server(GCVLA_SERVER_BINARY,
                                     {"--openpi_listen", "127.0.0.1:0"}, log);
  EXPECT_TRUE(server.address().empty());  // it never served
  std::ifstream in(log);
  const std::string text((std::istreambuf_iterator<char>(in)),
                         std::istreambuf_iterator<char>());
  EXPECT_THAT(text, ::testing::HasSubstr(
                        "--openpi_mapping is required with --openpi_listen"));
}

}  // namespace
}  // namespace gcvla::openpi

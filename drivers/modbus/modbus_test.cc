// Loopback tests of the libmodbus client against the libmodbus server (127.0.0.1).
#include <errno.h>
#include <gtest/gtest.h>
#include <modbus.h>

#include "modbus/link.h"

namespace photopose::modbus {
namespace {

ServerOptions AnyPort() {
  ServerOptions options;
  options.port = 0;
  options.registers = 200;
  return options;
}

ClientOptions To(const Server& server) {
  ClientOptions options;
  options.port = server.port();
  options.timeout_s = 0.5;
  return options;
}

TEST(Modbus, WritesAndReadsRegisterBlocks) {
  Server server(AnyPort());
  server.Write(10, {7, 8});
  server.Start();
  ASSERT_GT(server.port(), 0);
  Client client(To(server));
  client.Connect();
  EXPECT_EQ(client.ReadHolding(10, 2), (std::vector<uint16_t>{7, 8}));
  std::vector<uint16_t> block(123);
  for (size_t i = 0; i < block.size(); ++i) block[i] = static_cast<uint16_t>(0xFF00 + i);
  client.WriteHolding(50, block);
  EXPECT_EQ(server.Read(50, 123), block);
  EXPECT_EQ(client.ReadHolding(50, 123), block);
  EXPECT_EQ(server.requests(), 3u);
}

TEST(Modbus, ExceptionReplyKeepsTheLink) {
  Server server(AnyPort());
  server.Start();
  Client client(To(server));
  client.Connect();
  try {
    client.ReadHolding(190, 20);  // beyond the 200 registers served
    FAIL() << "expected an exception reply";
  } catch (const LinkError& e) {
    EXPECT_EQ(e.errnum(), EMBXILADD);
    EXPECT_TRUE(e.is_exception_reply());
    EXPECT_NE(std::string(e.what()).find("read_holding(address=190, count=20)"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(client.connected());
  EXPECT_EQ(client.ReadHolding(0, 1).size(), 1u);
}

TEST(Modbus, RefusesOutOfRangeRequestsBeforeSending) {
  Client client(ClientOptions{});
  EXPECT_THROW(client.ReadHolding(0, 126), std::invalid_argument);
  EXPECT_THROW(client.WriteHolding(65535, {1, 2}), std::invalid_argument);
  EXPECT_THROW(client.ReadHolding(-1, 1), std::invalid_argument);
  ClientOptions bad;
  bad.timeout_s = 0;
  EXPECT_THROW(Client{bad}, std::invalid_argument);
}

TEST(Modbus, ReportsALostServerAndReconnects) {
  auto server = std::make_unique<Server>(AnyPort());
  server->Start();
  const int port = server->port();
  Client client(To(*server));
  client.Connect();
  client.WriteHolding(0, {42});
  server.reset();  // the PLC goes away
  EXPECT_THROW(client.ReadHolding(0, 1), LinkError);
  EXPECT_FALSE(client.connected());
  try {
    client.ReadHolding(0, 1);
    FAIL() << "a closed link must refuse requests";
  } catch (const LinkError& e) {
    EXPECT_EQ(e.errnum(), ENOTCONN);
  }
  EXPECT_THROW(client.Connect(), LinkError);  // nobody listening
  ServerOptions again = AnyPort();
  again.port = port;
  Server restarted(again);
  restarted.Start();
  client.Connect();
  EXPECT_EQ(client.ReadHolding(0, 1), std::vector<uint16_t>{0});  // a fresh register image
}

}  // namespace
}  // namespace photopose::modbus

#include <arv.h>
#include <gtest/gtest.h>

#include <stdexcept>
#include <string>
#include <vector>

#include "aravis/gvcp.h"
#include "aravis/options.h"

using namespace photopose::aravis;

TEST(AravisOptions, DefaultsNeedOnlyAnAddress) {
  Options o;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o.address = "127.0.0.1";
  EXPECT_NO_THROW(o.Check());
}

// Check()'s message for options changed by `change` from `start`; "" if accepted.
template <typename Change>
std::string CheckMessage(Change change, Options start = {}) {
  change(start);
  try {
    start.Check();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(AravisOptions, RejectsBadSettingsByName) {
  Options by_address;
  by_address.address = "127.0.0.1";
  auto message = [&](auto change) { return CheckMessage(change, by_address); };
  EXPECT_NE(message([](Options& o) { o.address = "camera-1"; }).find("address"), std::string::npos);
  EXPECT_NE(message([](Options& o) { o.pixel_format = "RGB8"; }).find("pixel_format"), std::string::npos);
  EXPECT_NE(message([](Options& o) { o.exposure_us = 0; }).find("exposure_us"), std::string::npos);
  EXPECT_NE(message([](Options& o) { o.roi = {0, 0, 100, 0}; }).find("roi"), std::string::npos);
  EXPECT_NE(message([](Options& o) { o.packet_size = 100; }).find("packet_size"), std::string::npos);
  EXPECT_NE(message([](Options& o) { o.n_buffers = 1; }).find("n_buffers"), std::string::npos);
  EXPECT_NE(message([](Options& o) { o.interface_address = "eth0"; }).find("interface_address"), std::string::npos);
  EXPECT_EQ(message([](Options& o) { o.roi = {8, 4, 64, 32}; }), "");
}

TEST(AravisOptions, ParsesTriggerNames) {
  EXPECT_EQ(ParseTriggerMode("free_run"), TriggerMode::kFreeRun);
  EXPECT_EQ(ParseTriggerMode("software"), TriggerMode::kSoftware);
  EXPECT_EQ(ParseTriggerMode("line"), TriggerMode::kLine);
  EXPECT_THROW(ParseTriggerMode("Software"), std::invalid_argument);
  EXPECT_EQ(ParseTriggerEdge("falling"), TriggerEdge::kFalling);
  EXPECT_THROW(ParseTriggerEdge("both"), std::invalid_argument);
  EXPECT_STREQ(ToString(ParseTriggerMode("line")), "line");
}

TEST(AravisOptions, PixelFormats) {
  EXPECT_EQ(BytesPerPixel("Mono8"), 1);
  EXPECT_EQ(BytesPerPixel("Mono12"), 2);
  EXPECT_EQ(BytesPerPixel("Mono16"), 2);
  EXPECT_THROW(BytesPerPixel("Mono10Packed"), std::invalid_argument);
}

// Checked against the real enum, so a change in Aravis's numbering fails here.
TEST(AravisStatus, OnlySuccessIsAGoodFrame) {
  EXPECT_EQ(StatusFromArvBuffer(ARV_BUFFER_STATUS_SUCCESS), FrameStatus::kOk);
  EXPECT_EQ(StatusFromArvBuffer(ARV_BUFFER_STATUS_ABORTED), FrameStatus::kAborted);
  for (int s : {ARV_BUFFER_STATUS_UNKNOWN, ARV_BUFFER_STATUS_CLEARED, ARV_BUFFER_STATUS_TIMEOUT, ARV_BUFFER_STATUS_MISSING_PACKETS,
                ARV_BUFFER_STATUS_WRONG_PACKET_ID, ARV_BUFFER_STATUS_SIZE_MISMATCH, ARV_BUFFER_STATUS_FILLING})
    EXPECT_EQ(StatusFromArvBuffer(s), FrameStatus::kIncomplete) << s;
}

TEST(AravisBackoff, DoublesUpToTheCapAndResets) {
  Backoff b(0.2, 1.0);
  EXPECT_DOUBLE_EQ(b.NextDelay(), 0.2);
  EXPECT_DOUBLE_EQ(b.NextDelay(), 0.4);
  EXPECT_DOUBLE_EQ(b.NextDelay(), 0.8);
  EXPECT_DOUBLE_EQ(b.NextDelay(), 1.0);
  EXPECT_DOUBLE_EQ(b.NextDelay(), 1.0);
  EXPECT_EQ(b.attempts(), 5);
  b.Reset();
  EXPECT_DOUBLE_EQ(b.NextDelay(), 0.2);
}

// A DISCOVERY_ACK as a camera sends it: header, then the 0xF8 bytes of bootstrap registers.
std::vector<uint8_t> Ack(uint16_t id, const std::string& serial) {
  std::vector<uint8_t> a(8 + 0xF8, 0);
  const uint8_t header[8] = {0x00, 0x00, 0x00, 0x03, 0x00, 0xf8, static_cast<uint8_t>(id >> 8), static_cast<uint8_t>(id)};
  std::copy(header, header + 8, a.begin());
  uint8_t* p = a.data() + 8;
  const uint8_t mac[6] = {0x00, 0x30, 0x53, 0x1a, 0x2b, 0x3c};
  std::copy(mac, mac + 6, p + 0x0A);
  const uint8_t ip[4] = {192, 168, 10, 20};
  std::copy(ip, ip + 4, p + 0x24);
  auto put = [&](size_t offset, const std::string& text) { std::copy(text.begin(), text.end(), p + offset); };
  put(0x48, "Basler"), put(0x68, "acA2440-20gm"), put(0xD8, serial), put(0xE8, "cell-7-left");
  return a;
}

TEST(Gvcp, DiscoveryCommand) {
  auto cmd = GvcpDiscoveryCommand(0x1234);
  const uint8_t expected[8] = {0x42, 0x01, 0x00, 0x02, 0x00, 0x00, 0x12, 0x34};
  for (int i = 0; i < 8; ++i) EXPECT_EQ(cmd[i], expected[i]) << i;
}

TEST(Gvcp, DiscoveryAckGivesTheCamerasIdentity) {
  auto ack = Ack(0x1234, "22012345");
  auto parsed = ParseGvcpDiscoveryAck(ack.data(), ack.size(), 0x1234);
  ASSERT_TRUE(parsed.has_value());
  EXPECT_EQ(parsed->address, "192.168.10.20");
  EXPECT_EQ(parsed->mac, "00:30:53:1a:2b:3c");
  EXPECT_EQ(parsed->vendor, "Basler");
  EXPECT_EQ(parsed->model, "acA2440-20gm");
  EXPECT_EQ(parsed->serial, "22012345");
  EXPECT_EQ(parsed->user_name, "cell-7-left");
  // A serial filling its whole 16-byte field has no terminating NUL.
  auto full = Ack(0x1234, "ABCDEFGHIJKLMNOP");
  EXPECT_EQ(ParseGvcpDiscoveryAck(full.data(), full.size(), 0x1234)->serial, "ABCDEFGHIJKLMNOP");
}

TEST(Gvcp, OtherPacketsAreNotDiscoveryAnswers) {
  auto ack = Ack(0x1234, "S1");
  EXPECT_FALSE(ParseGvcpDiscoveryAck(ack.data(), ack.size(), 0x1235));  // another request's answer
  EXPECT_FALSE(ParseGvcpDiscoveryAck(ack.data(), ack.size() - 1, 0x1234));  // truncated
  EXPECT_FALSE(ParseGvcpDiscoveryAck(ack.data(), 7, 0x1234));
  auto bad = ack;
  bad[1] = 0x01;  // a status other than success
  EXPECT_FALSE(ParseGvcpDiscoveryAck(bad.data(), bad.size(), 0x1234));
  bad = ack, bad[3] = 0x81;  // a READREG_ACK
  EXPECT_FALSE(ParseGvcpDiscoveryAck(bad.data(), bad.size(), 0x1234));
  bad = ack, bad[5] = 0x10;  // length field shorter than the registers
  EXPECT_FALSE(ParseGvcpDiscoveryAck(bad.data(), bad.size(), 0x1234));
}

TEST(AravisOptions, OpeningBySerialNeedsAnExplicitDiscoveryScope) {
  auto message = [](auto change) { return CheckMessage(change); };
  EXPECT_NE(message([](Options& o) { o.serial = "S1"; }).find("never broadcasts on every interface"), std::string::npos);
  EXPECT_EQ(message([](Options& o) { o.serial = "S1", o.discovery_interface = "192.168.10.1"; }), "");
  EXPECT_EQ(message([](Options& o) { o.serial = "S1", o.discovery_addresses = {"192.168.10.20", "192.168.10.21"}; }), "");
  EXPECT_NE(message([](Options& o) { o.serial = "S1", o.discovery_addresses = {"cam1"}; }).find("discovery_addresses"),
            std::string::npos);
  EXPECT_NE(message([](Options& o) { o.address = "192.168.10.20", o.discovery_interface = "192.168.10.1"; })
                .find("only when opening by serial"),
            std::string::npos);
  EXPECT_NE(message([](Options& o) { o.address = "127.0.0.1", o.link_timeout_s = 0; }).find("link_timeout_s"),
            std::string::npos);
  EXPECT_NE(message([](Options& o) { o.address = "127.0.0.1", o.heartbeat_timeout_ms = 500; }).find("heartbeat_timeout_ms"),
            std::string::npos);
  EXPECT_NE(message([](Options&) {}).find("address or serial"), std::string::npos);
}

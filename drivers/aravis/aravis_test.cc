#include <arv.h>
#include <gtest/gtest.h>

#include <stdexcept>

#include "aravis/gvcp.h"
#include "aravis/options.h"

using namespace photopose::aravis;

TEST(AravisOptions, DefaultsNeedOnlyAnAddress) {
  Options o;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o.address = "127.0.0.1";
  EXPECT_NO_THROW(o.Check());
}

TEST(AravisOptions, RejectsBadSettingsByName) {
  auto message = [](auto change) {
    Options o;
    o.address = "127.0.0.1";
    change(o);
    try {
      o.Check();
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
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

TEST(Gvcp, DiscoveryCommandAndAck) {
  auto cmd = GvcpDiscoveryCommand(0x1234);
  const uint8_t expected[8] = {0x42, 0x01, 0x00, 0x02, 0x00, 0x00, 0x12, 0x34};
  for (int i = 0; i < 8; ++i) EXPECT_EQ(cmd[i], expected[i]) << i;
  const uint8_t ack[12] = {0x00, 0x00, 0x00, 0x03, 0x00, 0xf8, 0x12, 0x34, 0, 0, 0, 0};
  EXPECT_TRUE(IsGvcpDiscoveryAck(ack, sizeof ack, 0x1234));
  EXPECT_FALSE(IsGvcpDiscoveryAck(ack, sizeof ack, 0x1235));  // another request's answer
  EXPECT_FALSE(IsGvcpDiscoveryAck(ack, 7, 0x1234));            // truncated
  uint8_t refused[12];
  std::copy(ack, ack + 12, refused);
  refused[1] = 0x01;  // a status other than success
  EXPECT_FALSE(IsGvcpDiscoveryAck(refused, sizeof refused, 0x1234));
  refused[1] = 0x00, refused[3] = 0x81;  // a READREG_ACK is not a discovery answer
  EXPECT_FALSE(IsGvcpDiscoveryAck(refused, sizeof refused, 0x1234));
}

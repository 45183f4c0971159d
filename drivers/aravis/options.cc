#include "aravis/options.h"

#include <arpa/inet.h>

#include <algorithm>

#include "common/check.h"

namespace photopose::aravis {

bool IsIpv4(const std::string& text) {
  in_addr addr{};
  return inet_pton(AF_INET, text.c_str(), &addr) == 1;
}

int BytesPerPixel(const std::string& pixel_format) {
  if (pixel_format == "Mono8") return 1;
  if (pixel_format == "Mono12" || pixel_format == "Mono16") return 2;
  PHOTOPOSE_CHECK(false, "pixel_format must be Mono8, Mono12 or Mono16, got '", pixel_format, "'");
  return 0;
}

void Options::Check() const {
  if (address.empty()) {
    PHOTOPOSE_CHECK(!serial.empty(), "address or serial is required (the camera's IPv4 address or serial number)");
    PHOTOPOSE_CHECK(!discovery_addresses.empty() || !discovery_interface.empty(),
                    "opening by serial needs discovery_addresses (unicast) or discovery_interface (broadcast on that "
                    "interface only): photopose never broadcasts on every interface");
  } else {
    PHOTOPOSE_CHECK(IsIpv4(address), "address must be the camera's IPv4 address, got '", address, "'");
    PHOTOPOSE_CHECK(discovery_addresses.empty() && discovery_interface.empty(),
                    "discovery_addresses and discovery_interface apply only when opening by serial (without address)");
  }
  for (const std::string& a : discovery_addresses)
    PHOTOPOSE_CHECK(IsIpv4(a), "discovery_addresses must be IPv4 addresses, got '", a, "'");
  PHOTOPOSE_CHECK(discovery_interface.empty() || IsIpv4(discovery_interface),
                  "discovery_interface must be a local IPv4 address, got '", discovery_interface, "'");
  PHOTOPOSE_CHECK(discovery_timeout_s > 0 && discovery_timeout_s <= 10, "discovery_timeout_s must be in (0, 10], got ",
                  discovery_timeout_s);
  PHOTOPOSE_CHECK(interface_address.empty() || IsIpv4(interface_address),
                  "interface_address must be an IPv4 address, got '", interface_address, "'");
  BytesPerPixel(pixel_format);
  PHOTOPOSE_CHECK(std::isnan(exposure_us) || exposure_us > 0, "exposure_us must be > 0, got ", exposure_us);
  PHOTOPOSE_CHECK(std::isnan(gain) || std::isfinite(gain), "gain must be finite");
  PHOTOPOSE_CHECK(std::isnan(frame_rate_hz) || frame_rate_hz > 0, "frame_rate_hz must be > 0, got ", frame_rate_hz);
  PHOTOPOSE_CHECK(!roi.IsSet() || (roi.x >= 0 && roi.y >= 0 && roi.width > 0 && roi.height > 0),
                  "roi must be x >= 0, y >= 0, width > 0, height > 0, got ", roi.x, ",", roi.y, ",", roi.width, ",",
                  roi.height);
  PHOTOPOSE_CHECK(packet_size == 0 || (packet_size >= 576 && packet_size <= 65000),
                  "packet_size must be 576..65000 bytes (or 0 to keep the camera's), got ", packet_size);
  PHOTOPOSE_CHECK(trigger != TriggerMode::kLine || !trigger_line.empty(), "trigger_line must name a line (e.g. Line1)");
  PHOTOPOSE_CHECK(n_buffers >= 2 && n_buffers <= 256, "n_buffers must be 2..256, got ", n_buffers);
  PHOTOPOSE_CHECK(reconnect_min_s > 0 && reconnect_max_s >= reconnect_min_s,
                  "reconnect delays must satisfy 0 < reconnect_min_s <= reconnect_max_s");
  PHOTOPOSE_CHECK(link_timeout_s >= 0.01 && link_timeout_s <= 5, "link_timeout_s must be 0.01..5 s, got ", link_timeout_s);
  // Aravis 0.8 sends a heartbeat every second: a shorter camera timeout would drop control.
  PHOTOPOSE_CHECK(heartbeat_timeout_ms == 0 || (heartbeat_timeout_ms >= 1500 && heartbeat_timeout_ms <= 600000),
                  "heartbeat_timeout_ms must be 1500..600000 (or 0 to keep the camera's), got ", heartbeat_timeout_ms);
}

TriggerMode ParseTriggerMode(const std::string& name) {
  if (name == "free_run") return TriggerMode::kFreeRun;
  if (name == "software") return TriggerMode::kSoftware;
  if (name == "line") return TriggerMode::kLine;
  PHOTOPOSE_CHECK(false, "trigger must be free_run, software or line, got '", name, "'");
  return TriggerMode::kFreeRun;
}

TriggerEdge ParseTriggerEdge(const std::string& name) {
  if (name == "rising") return TriggerEdge::kRising;
  if (name == "falling") return TriggerEdge::kFalling;
  PHOTOPOSE_CHECK(false, "trigger_edge must be rising or falling, got '", name, "'");
  return TriggerEdge::kRising;
}

const char* ToString(TriggerMode mode) {
  switch (mode) {
    case TriggerMode::kFreeRun: return "free_run";
    case TriggerMode::kSoftware: return "software";
    case TriggerMode::kLine: return "line";
  }
  return "?";
}

const char* ToString(TriggerEdge edge) { return edge == TriggerEdge::kRising ? "rising" : "falling"; }

const char* ToString(FrameStatus status) {
  switch (status) {
    case FrameStatus::kOk: return "ok";
    case FrameStatus::kTimeout: return "timeout";
    case FrameStatus::kIncomplete: return "incomplete";
    case FrameStatus::kAborted: return "aborted";
  }
  return "?";
}

FrameStatus StatusFromArvBuffer(int s) {
  // Values of ArvBufferStatus (arvbuffer.h, 0.8): -1 UNKNOWN, 0 SUCCESS, 1 CLEARED, 2 TIMEOUT,
  // 3 MISSING_PACKETS, 4 WRONG_PACKET_ID, 5 SIZE_MISMATCH, 6 FILLING, 7 ABORTED.
  // A buffer in TIMEOUT did start arriving but was not completed in time (packets missing,
  // not resent): incomplete. kTimeout is for no frame at all, decided by the grab.
  switch (s) {
    case 0: return FrameStatus::kOk;
    case 7: return FrameStatus::kAborted;
    default: return FrameStatus::kIncomplete;
  }
}

double Backoff::NextDelay() {
  double delay = min_s_ * std::pow(2.0, std::min(attempts_, 30));
  ++attempts_;
  return std::min(delay, max_s_);
}

}  // namespace photopose::aravis

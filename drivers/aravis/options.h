#pragma once
// The pure part of the GigE Vision camera driver: settings and their checks, the mapping of
// Aravis buffer states to frame states, pixel formats, and the reconnect back-off. No I/O,
// so it is tested without a camera (aravis_test.cc).

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

namespace photopose::aravis {

enum class TriggerMode { kFreeRun, kSoftware, kLine };
enum class TriggerEdge { kRising, kFalling };

// A region of interest in sensor pixels; all zero keeps the camera's current region.
struct Roi {
  int x = 0, y = 0, width = 0, height = 0;
  bool IsSet() const { return width != 0 || height != 0 || x != 0 || y != 0; }
};

struct Options {
  // The camera: by IPv4 `address` (then a set `serial` must match), or by `serial` alone, found
  // by GVCP discovery in a scope given explicitly: unicast to `discovery_addresses` and/or one
  // broadcast out of the interface with local address `discovery_interface`. Never broadcast
  // on every interface (Aravis's discovery does).
  std::string address;
  std::string serial;
  std::vector<std::string> discovery_addresses;
  std::string discovery_interface;
  // Wait for discovery answers, by serial (stops once the serial answered); also the wait for
  // the camera's answer at open by address.
  double discovery_timeout_s = 1.0;
  std::string interface_address;  // local IPv4 address facing the camera; "" = the routed one
  std::string pixel_format = "Mono8";  // Mono8, Mono12 or Mono16 (12 bits come in 16-bit words)
  double exposure_us = std::numeric_limits<double>::quiet_NaN();  // NaN keeps the camera's value
  double gain = std::numeric_limits<double>::quiet_NaN();         // camera units (usually dB)
  double frame_rate_hz = std::numeric_limits<double>::quiet_NaN();  // free run only
  Roi roi;
  int packet_size = 0;  // GVSP packet size in bytes, 0 keeps the camera's value
  TriggerMode trigger = TriggerMode::kSoftware;
  std::string trigger_line = "Line0";  // for TriggerMode::kLine
  TriggerEdge trigger_edge = TriggerEdge::kRising;
  int n_buffers = 8;  // buffers in the stream's pool (frames held by the caller count)
  double reconnect_min_s = 0.2;  // first delay between reconnect attempts, doubled each time
  double reconnect_max_s = 5.0;  // longest delay between attempts
  // A control command not acknowledged within this is checked with a unicast discovery
  // waiting as long again; no answer means the camera is lost. Also the reconnect probe's wait.
  double link_timeout_s = 0.3;
  // Written to the camera's heartbeat timeout register (bootstrap 0x0938); 0 keeps the camera's.
  // How long a camera whose controller vanished stays locked to it (refusing a new controller).
  int heartbeat_timeout_ms = 0;

  // Throws std::invalid_argument naming the first bad setting.
  void Check() const;
};

// Parses "free_run" | "software" | "line", "rising" | "falling"; throws std::invalid_argument.
TriggerMode ParseTriggerMode(const std::string& name);
TriggerEdge ParseTriggerEdge(const std::string& name);
const char* ToString(TriggerMode mode);
const char* ToString(TriggerEdge edge);

// Bytes per pixel of a supported pixel format; throws std::invalid_argument otherwise.
int BytesPerPixel(const std::string& pixel_format);

bool IsIpv4(const std::string& text);

// What a grab found. Only kOk carries an image.
enum class FrameStatus { kOk, kTimeout, kIncomplete, kAborted };
const char* ToString(FrameStatus status);

// An ArvBufferStatus value (arvbuffer.h) as a frame status: anything but SUCCESS is not a
// good frame; ABORTED is kAborted, everything else (timed out with packets missing, missing
// packets, wrong packet id, size mismatch, still filling) is kIncomplete.
FrameStatus StatusFromArvBuffer(int arv_buffer_status);

// Exponential back-off between reconnect attempts: min, 2·min, 4·min, … capped at max.
class Backoff {
 public:
  Backoff(double min_s, double max_s) : min_s_(min_s), max_s_(max_s) {}
  double NextDelay();
  void Reset() { attempts_ = 0; }
  int attempts() const { return attempts_; }

 private:
  double min_s_, max_s_;
  int attempts_ = 0;
};

}  // namespace photopose::aravis

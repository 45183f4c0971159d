#pragma once
// GigE Vision camera on libaravis-0.8: a Device (control channel: settings, triggers,
// link state) and a Stream (GVSP receiver with a pool of buffers), composed by Camera,
// which also reconnects after the link is lost. Cameras are opened by IP address, or by
// serial number through this driver's own GVCP discovery in an explicit scope (gvcp.h):
// Aravis's discovery, which broadcasts on every interface, is never used.
//
// Not thread-safe: one thread grabs; frames (Buffer) may be released from any thread.

#include <atomic>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>

#include "aravis/options.h"

typedef struct _ArvBuffer ArvBuffer;
typedef struct _ArvCamera ArvCamera;
typedef struct _ArvDevice ArvDevice;
typedef struct _ArvStream ArvStream;

namespace photopose::aravis {

// The camera cannot be reached (control lost, no answer, refused): not a single bad frame.
class LinkError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Cumulative over the camera's lifetime, across reconnects.
struct Stats {
  // From Aravis's stream.
  uint64_t completed = 0, failures = 0, timeouts = 0, aborted = 0, underruns = 0;
  uint64_t missing_packets = 0, resent_packets = 0, missing_frames = 0, size_mismatch = 0;
  uint64_t transferred_bytes = 0;
  // From this driver's grabs.
  uint64_t delivered = 0, grab_timeouts = 0, incomplete = 0, stale_dropped = 0;
  uint64_t lost = 0, reconnects = 0;
  Stats& operator+=(const Stats& o);
};

// The camera's settings as read back after applying Options.
struct Info {
  std::string address, vendor, model, serial, pixel_format, trigger, trigger_selector, trigger_edge;
  int width = 0, height = 0, x = 0, y = 0, packet_size = 0, heartbeat_timeout_ms = 0;
  bool has_control = false;  // the camera's control channel privilege register grants control
  double exposure_us = 0, gain = 0, frame_rate_hz = 0;
  int64_t payload_bytes = 0;
};

class StreamHandle;

// A good frame's buffer, lent out of the pool; the destructor gives it back to its stream,
// or frees it if that stream is gone (closed or reconnected meanwhile).
class Buffer {
 public:
  Buffer(ArvBuffer* buffer, std::weak_ptr<StreamHandle> owner);
  ~Buffer();
  Buffer(const Buffer&) = delete;
  Buffer& operator=(const Buffer&) = delete;
  const void* data() const { return data_; }
  size_t size() const { return size_; }

 private:
  ArvBuffer* buffer_;
  std::weak_ptr<StreamHandle> owner_;
  const void* data_;
  size_t size_;
};

struct Frame {
  FrameStatus status = FrameStatus::kTimeout;
  std::shared_ptr<Buffer> buffer;  // only for kOk
  uint64_t frame_id = 0;
  int64_t timestamp_ns = 0;         // host wall clock when the leader packet arrived
  int64_t device_timestamp_ns = 0;  // the camera's clock
  int64_t handed_ns = 0;            // host wall clock when the driver handed the frame on
  int width = 0, height = 0, bytes_per_pixel = 1;
};

// Control channel: opens the device by address, applies settings, watches the link.
class Device {
 public:
  // Opens the camera at `address` (throws LinkError, std::invalid_argument).
  Device(const Options& options, const std::string& address);
  ~Device();
  Device(const Device&) = delete;
  Device& operator=(const Device&) = delete;
  ArvCamera* camera() const { return camera_; }
  bool control_lost() const { return control_lost_.load(); }
  void SoftwareTrigger();  // throws LinkError
  void StartAcquisition();
  void StopAcquisition();
  Info ReadInfo();

 private:
  void Apply(const Options& options, const std::string& address);
  static void OnControlLost(ArvDevice* device, void* self);
  ArvDevice* device_ = nullptr;
  ArvCamera* camera_ = nullptr;
  std::atomic<bool> control_lost_{false};
};

// GVSP receiver with a pool of n buffers of the camera's payload size.
class Stream {
 public:
  Stream(Device& device, int n_buffers);  // throws LinkError
  // Waits up to timeout_us for a frame (any status); nullptr on timeout.
  ArvBuffer* Pop(uint64_t timeout_us);
  ArvBuffer* TryPop();
  void Push(ArvBuffer* buffer);
  Stats ReadStats() const;
  const std::shared_ptr<StreamHandle>& handle() const { return handle_; }

 private:
  std::shared_ptr<StreamHandle> handle_;
};

class Camera {
 public:
  explicit Camera(Options options);  // checks options; does not connect
  ~Camera();
  void Open();   // throws LinkError when the camera cannot be reached
  void Close();  // idempotent
  // Issues a software trigger in software mode, then waits for the frame. Frames that are
  // not complete come back without a buffer. Throws LinkError when the link is found lost,
  // and while it is down (each call within timeout_s tries to reconnect, with back-off).
  // Finding the loss is bounded: a trigger not acknowledged within link_timeout_s, or no frame
  // within timeout_s, is followed by a unicast discovery waiting link_timeout_s; Aravis's
  // control-lost signal (heartbeat) ends a wait at once.
  Frame Grab(double timeout_s);
  Stats ReadStats() const;
  Info ReadInfo();
  bool connected() const { return device_ != nullptr; }
  const Options& options() const { return options_; }
  // The address in use: the configured one, or the one discovery found for the serial.
  const std::string& address() const { return address_; }

 private:
  // Finds the camera (by address, or by serial through discovery) waiting up to answer_s for
  // its answer, then opens it; throws LinkError when it does not answer.
  void Connect(double answer_s);
  // Issues the software trigger, bounded: see Grab.
  void Trigger();
  std::string Name() const;
  // With `camera_gone`, the teardown runs on a detached thread: Aravis then waits out its GVCP
  // retries (stopping the stream channel, leaving control), seconds a grab should not block.
  void Disconnect(bool camera_gone = false);
  [[noreturn]] void Lost(const std::string& why);
  // Lost() when Aravis signalled control-lost (the camera stopped answering heartbeats).
  void LostIfControlLost();
  void Reconnect(double deadline_s);
  Options options_;
  std::string address_;
  std::shared_ptr<Device> device_;  // shared with a software trigger still waiting for its ack
  std::unique_ptr<Stream> stream_;
  Stats past_;     // of streams already closed
  Stats counts_;   // this driver's own counters
  Backoff backoff_;
  double next_attempt_s_ = 0;
  std::string lost_reason_;
};

}  // namespace photopose::aravis

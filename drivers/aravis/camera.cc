#include "aravis/camera.h"

#include <arpa/inet.h>
#include <arv.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <future>
#include <thread>

#include "aravis/gvcp.h"
#include "common/check.h"

namespace photopose::aravis {
namespace {

// GigE Vision bootstrap registers: heartbeat timeout in ms, control channel privilege (CCP).
constexpr uint32_t kHeartbeatTimeoutRegister = 0x0938, kControlPrivilegeRegister = 0x0A00;
// A wait for a frame is cut in slices this long to notice Aravis's control-lost signal.
constexpr double kWaitSliceS = 0.05;

int Ms(double s) { return static_cast<int>(std::lround(s * 1000)); }

double NowS() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
int64_t WallNs() { return g_get_real_time() * 1000; }

// Throws LinkError with the GError's message, and frees it.
void ThrowIf(GError* error, const std::string& what) {
  if (error == nullptr) return;
  std::string message = what + ": " + error->message;
  g_error_free(error);
  throw LinkError(message);
}

// A setting the camera refused is the caller's error (ValueError), not a lost link.
void RefuseIf(GError* error, const std::string& what) {
  if (error == nullptr) return;
  std::string message = what + ": " + error->message;
  g_error_free(error);
  throw std::invalid_argument(message);
}

// The local address the kernel routes to `camera` from: connect() on a UDP socket sends nothing.
std::string RoutedInterface(const std::string& camera) {
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in to{}, local{};
  to.sin_family = AF_INET;
  to.sin_port = htons(kGvcpPort);
  inet_pton(AF_INET, camera.c_str(), &to.sin_addr);
  socklen_t len = sizeof local;
  bool ok = fd >= 0 && connect(fd, reinterpret_cast<sockaddr*>(&to), sizeof to) == 0 &&
            getsockname(fd, reinterpret_cast<sockaddr*>(&local), &len) == 0;
  if (fd >= 0) close(fd);
  if (!ok) throw LinkError("no route to camera " + camera);
  char text[INET_ADDRSTRLEN];
  inet_ntop(AF_INET, &local.sin_addr, text, sizeof text);
  return text;
}

uint64_t Info64(ArvStream* stream, const char* name) { return arv_stream_get_info_uint64_by_name(stream, name); }

}  // namespace

Stats& Stats::operator+=(const Stats& o) {
  completed += o.completed, failures += o.failures, timeouts += o.timeouts, aborted += o.aborted;
  underruns += o.underruns, missing_packets += o.missing_packets, resent_packets += o.resent_packets;
  missing_frames += o.missing_frames, size_mismatch += o.size_mismatch, transferred_bytes += o.transferred_bytes;
  delivered += o.delivered, grab_timeouts += o.grab_timeouts, incomplete += o.incomplete;
  stale_dropped += o.stale_dropped, lost += o.lost, reconnects += o.reconnects;
  return *this;
}

// Owns the ArvStream; lent Buffers hold it weakly, so closing never waits for the caller's frames.
class StreamHandle {
 public:
  explicit StreamHandle(ArvStream* stream) : stream(stream) {}
  ~StreamHandle() { g_object_unref(stream); }
  ArvStream* stream;
};

Buffer::Buffer(ArvBuffer* buffer, std::weak_ptr<StreamHandle> owner) : buffer_(buffer), owner_(std::move(owner)) {
  data_ = arv_buffer_get_image_data(buffer_, &size_);
}
Buffer::~Buffer() {
  if (auto stream = owner_.lock())
    arv_stream_push_buffer(stream->stream, buffer_);
  else
    g_object_unref(buffer_);  // popped buffers belong to us, not to the stream
}

// ---------------------------------------------------------------- Device

Device::Device(const Options& o, const std::string& address) {
  std::string local = o.interface_address.empty() ? RoutedInterface(address) : o.interface_address;
  GInetAddress* interface_address = g_inet_address_new_from_string(local.c_str());
  GInetAddress* device_address = g_inet_address_new_from_string(address.c_str());
  GError* error = nullptr;
  device_ = arv_gv_device_new(interface_address, device_address, &error);
  g_object_unref(interface_address);
  g_object_unref(device_address);
  ThrowIf(error, "cannot open camera at " + address);
  if (device_ == nullptr) throw LinkError("cannot open camera at " + address);
  g_signal_connect(device_, "control-lost", G_CALLBACK(&Device::OnControlLost), this);
  camera_ = arv_camera_new_with_device(device_, &error);
  if (error != nullptr) {
    g_object_unref(device_);
    device_ = nullptr;
    ThrowIf(error, "camera at " + address);
  }
  try {
    Apply(o, address);
  } catch (...) {
    g_object_unref(camera_);
    g_object_unref(device_);
    throw;
  }
}

Device::~Device() {
  g_signal_handlers_disconnect_by_data(device_, this);
  g_object_unref(camera_);
  g_object_unref(device_);
}

void Device::OnControlLost(ArvDevice*, void* self) { static_cast<Device*>(self)->control_lost_ = true; }

void Device::Apply(const Options& o, const std::string& address) {
  GError* error = nullptr;
  // Refuse values outside the camera's limits instead of writing them anyway (Aravis's default).
  arv_camera_set_range_check_policy(camera_, ARV_RANGE_CHECK_POLICY_ENABLE);
  if (!o.serial.empty()) {
    const char* serial = arv_camera_get_device_serial_number(camera_, &error);
    ThrowIf(error, "reading the serial number");
    if (serial == nullptr || o.serial != serial)
      throw std::invalid_argument("the camera at " + address + " has serial number '" + (serial ? serial : "") +
                                  "', not '" + o.serial + "'");
  }
  if (o.heartbeat_timeout_ms > 0) {
    arv_device_write_register(device_, kHeartbeatTimeoutRegister, static_cast<guint32>(o.heartbeat_timeout_ms), &error);
    RefuseIf(error, "heartbeat_timeout_ms");
  }
  arv_camera_set_acquisition_mode(camera_, ARV_ACQUISITION_MODE_CONTINUOUS, &error);
  ThrowIf(error, "setting continuous acquisition");
  arv_camera_set_pixel_format_from_string(camera_, o.pixel_format.c_str(), &error);
  RefuseIf(error, "pixel_format " + o.pixel_format);
  if (o.roi.IsSet()) {
    arv_camera_set_region(camera_, o.roi.x, o.roi.y, o.roi.width, o.roi.height, &error);
    RefuseIf(error, "roi");
    int x, y, w, h;
    arv_camera_get_region(camera_, &x, &y, &w, &h, &error);
    ThrowIf(error, "reading the region");
    if (x != o.roi.x || y != o.roi.y || w != o.roi.width || h != o.roi.height)
      throw std::invalid_argument("roi: the camera set " + std::to_string(x) + "," + std::to_string(y) + "," +
                                  std::to_string(w) + "," + std::to_string(h) + " instead (limits or increments)");
  }
  if (!std::isnan(o.exposure_us)) {
    arv_camera_set_exposure_time(camera_, o.exposure_us, &error);
    RefuseIf(error, "exposure_us");
  }
  if (!std::isnan(o.gain)) {
    arv_camera_set_gain(camera_, o.gain, &error);
    RefuseIf(error, "gain");
  }
  if (o.packet_size > 0) {
    arv_camera_gv_set_packet_size(camera_, o.packet_size, &error);
    RefuseIf(error, "packet_size");
  }
  switch (o.trigger) {
    case TriggerMode::kFreeRun:
      arv_camera_clear_triggers(camera_, &error);
      RefuseIf(error, "trigger free_run");
      if (!std::isnan(o.frame_rate_hz)) {
        arv_camera_set_frame_rate(camera_, o.frame_rate_hz, &error);
        RefuseIf(error, "frame_rate_hz");
      }
      break;
    case TriggerMode::kSoftware: {
      const bool supported = arv_camera_is_software_trigger_supported(camera_, &error);
      ThrowIf(error, "asking whether the camera has a software trigger");
      if (!supported) throw std::invalid_argument("trigger software: the camera has no software trigger");
      arv_camera_set_trigger(camera_, "Software", &error);
      RefuseIf(error, "trigger software");
      break;
    }
    case TriggerMode::kLine:
      arv_camera_set_trigger(camera_, o.trigger_line.c_str(), &error);
      RefuseIf(error, "trigger_line " + o.trigger_line);
      arv_camera_set_string(camera_, "TriggerActivation",
                            o.trigger_edge == TriggerEdge::kRising ? "RisingEdge" : "FallingEdge", &error);
      RefuseIf(error, std::string("trigger_edge ") + ToString(o.trigger_edge));
      break;
  }
}

void Device::SoftwareTrigger() {
  GError* error = nullptr;
  arv_camera_software_trigger(camera_, &error);
  ThrowIf(error, "software trigger");
}

void Device::StartAcquisition() {
  GError* error = nullptr;
  arv_camera_start_acquisition(camera_, &error);
  ThrowIf(error, "starting acquisition");
}

void Device::StopAcquisition() {
  GError* error = nullptr;
  arv_camera_stop_acquisition(camera_, &error);
  if (error != nullptr) g_error_free(error);  // closing anyway
}

Info Device::ReadInfo() {
  Info info;
  GError* error = nullptr;
  auto text = [](const char* s) { return std::string(s ? s : ""); };
  info.vendor = text(arv_camera_get_vendor_name(camera_, &error));
  if (!error) info.model = text(arv_camera_get_model_name(camera_, &error));
  if (!error) info.serial = text(arv_camera_get_device_serial_number(camera_, &error));
  if (!error) info.pixel_format = text(arv_camera_get_pixel_format_as_string(camera_, &error));
  if (!error) arv_camera_get_region(camera_, &info.x, &info.y, &info.width, &info.height, &error);
  if (!error) info.packet_size = static_cast<int>(arv_camera_gv_get_packet_size(camera_, &error));
  if (!error) info.payload_bytes = arv_camera_get_payload(camera_, &error);
  ThrowIf(error, "reading the camera's settings");
  // Optional features: a camera without them reports NaN.
  info.exposure_us = arv_camera_get_exposure_time(camera_, &error);
  if (error) g_clear_error(&error), info.exposure_us = NAN;
  info.gain = arv_camera_get_gain(camera_, &error);
  if (error) g_clear_error(&error), info.gain = NAN;
  info.frame_rate_hz = arv_camera_get_frame_rate(camera_, &error);
  if (error) g_clear_error(&error), info.frame_rate_hz = NAN;
  info.trigger = text(arv_camera_get_string(camera_, "TriggerMode", &error));
  if (error) g_clear_error(&error), info.trigger = "";
  if (info.trigger == "On") {
    info.trigger = text(arv_camera_get_trigger_source(camera_, &error));
    if (error) g_clear_error(&error);
    info.trigger_edge = text(arv_camera_get_string(camera_, "TriggerActivation", &error));
    if (error) g_clear_error(&error);
    info.trigger_selector = text(arv_camera_get_string(camera_, "TriggerSelector", &error));
    if (error) g_clear_error(&error);
  }
  guint32 heartbeat_ms = 0;
  if (arv_device_read_register(device_, kHeartbeatTimeoutRegister, &heartbeat_ms, &error))
    info.heartbeat_timeout_ms = static_cast<int>(heartbeat_ms);
  if (error) g_clear_error(&error);
  guint32 privilege = 0;  // bit 0 exclusive access, bit 1 control access
  if (arv_device_read_register(device_, kControlPrivilegeRegister, &privilege, &error))
    info.has_control = (privilege & 0x3) != 0;
  if (error) g_clear_error(&error);
  return info;
}

// ---------------------------------------------------------------- Stream

Stream::Stream(Device& device, int n_buffers) {
  GError* error = nullptr;
  ArvStream* stream = arv_camera_create_stream(device.camera(), nullptr, nullptr, &error);
  ThrowIf(error, "creating the stream");
  if (stream == nullptr) throw LinkError("creating the stream failed");
  handle_ = std::make_shared<StreamHandle>(stream);
  // A receive buffer smaller than a frame drops packets whenever the reader falls behind.
  if (ARV_IS_GV_STREAM(stream))
    g_object_set(stream, "socket-buffer", ARV_GV_STREAM_SOCKET_BUFFER_AUTO, "packet-resend",
                 ARV_GV_STREAM_PACKET_RESEND_ALWAYS, nullptr);
  guint payload = arv_camera_get_payload(device.camera(), &error);
  ThrowIf(error, "reading the payload size");
  for (int i = 0; i < n_buffers; ++i) arv_stream_push_buffer(stream, arv_buffer_new_allocate(payload));
}

ArvBuffer* Stream::Pop(uint64_t timeout_us) { return arv_stream_timeout_pop_buffer(handle_->stream, timeout_us); }
ArvBuffer* Stream::TryPop() { return arv_stream_try_pop_buffer(handle_->stream); }
void Stream::Push(ArvBuffer* buffer) { arv_stream_push_buffer(handle_->stream, buffer); }

Stats Stream::ReadStats() const {
  ArvStream* s = handle_->stream;
  Stats st;
  st.completed = Info64(s, "n_completed_buffers");
  st.failures = Info64(s, "n_failures");
  st.timeouts = Info64(s, "n_timeouts");
  st.aborted = Info64(s, "n_aborted");
  st.underruns = Info64(s, "n_underruns");
  st.missing_packets = Info64(s, "n_missing_packets");
  st.resent_packets = Info64(s, "n_resent_packets");
  st.missing_frames = Info64(s, "n_missing_frames");
  st.size_mismatch = Info64(s, "n_size_mismatch_errors");
  st.transferred_bytes = Info64(s, "n_transferred_bytes");
  return st;
}

// ---------------------------------------------------------------- Camera

Camera::Camera(Options options)
    : options_(std::move(options)), address_(options_.address),
      backoff_(options_.reconnect_min_s, options_.reconnect_max_s) {
  options_.Check();
}

std::string Camera::Name() const {
  if (options_.address.empty())
    return "camera with serial " + options_.serial + (address_.empty() ? "" : " (at " + address_ + ")");
  return "camera at " + options_.address;
}

Camera::~Camera() { Disconnect(); }

void Camera::Open() {
  // Opening is not bounded by a grab's timeout: a slow first answer must not fail it.
  if (!connected()) Connect(std::max(options_.discovery_timeout_s, options_.link_timeout_s));
}

void Camera::Close() {
  Disconnect();
  lost_reason_.clear();
}

void Camera::Connect(double answer_s) {
  if (options_.address.empty()) {
    std::vector<DiscoveryAck> found;
    try {
      found = GvcpDiscover({options_.discovery_addresses, options_.discovery_interface}, Ms(answer_s), options_.serial);
    } catch (const std::invalid_argument& e) {
      if (counts_.lost == 0) throw;  // a wrong setting, at open
      throw LinkError(e.what());     // the interface went away meanwhile
    }
    std::string match, seen;
    for (const auto& f : found) {
      if (f.serial == options_.serial) match = f.address;
      seen += (seen.empty() ? "" : ", ") + f.serial + " at " + f.address;
    }
    if (match.empty())
      throw LinkError("no camera with serial " + options_.serial + " answers GVCP discovery" +
                      (seen.empty() ? "" : " (found: " + seen + ")"));
    address_ = match;
  } else if (!GvcpAnswers(address_, Ms(answer_s))) {
    throw LinkError("no camera answers at " + address_ + " (GVCP discovery, unicast)");
  }
  auto device = std::make_shared<Device>(options_, address_);
  auto stream = std::make_unique<Stream>(*device, options_.n_buffers);
  device->StartAcquisition();
  device_ = std::move(device);
  stream_ = std::move(stream);
}

void Camera::Disconnect(bool camera_gone) {
  if (stream_) past_ += stream_->ReadStats();
  if (camera_gone) {  // a trigger thread may still hold the device: it is freed by whichever ends last
    std::thread([stream = std::move(stream_), device = std::move(device_)]() mutable {
      stream.reset();
      device.reset();
    }).detach();
    return;
  }
  if (device_) device_->StopAcquisition();
  stream_.reset();  // it stops the camera's stream channel through the device, so first
  device_.reset();
}

void Camera::Lost(const std::string& why) {
  lost_reason_ = why;
  ++counts_.lost;
  Disconnect(/*camera_gone=*/true);
  next_attempt_s_ = NowS() + backoff_.NextDelay();
  throw LinkError(Name() + " lost: " + why);
}

void Camera::LostIfControlLost() {
  if (device_->control_lost()) Lost("control channel lost (no heartbeat answer)");
}

void Camera::Reconnect(double deadline_s) {
  while (!connected()) {
    double now = NowS();
    if (now >= next_attempt_s_) {
      try {
        Connect(std::min(options_.address.empty() ? options_.discovery_timeout_s : options_.link_timeout_s,
                         std::max(deadline_s - now, 0.01)));
        ++counts_.reconnects;
        backoff_.Reset();
        lost_reason_.clear();
        return;
      } catch (const LinkError&) {
        next_attempt_s_ = NowS() + backoff_.NextDelay();
      }
    }
    now = NowS();
    if (now >= deadline_s || next_attempt_s_ >= deadline_s) break;
    std::this_thread::sleep_for(std::chrono::duration<double>(next_attempt_s_ - now));
  }
  if (!connected())
    throw LinkError(Name() + " lost" + (lost_reason_.empty() ? "" : " (" + lost_reason_ + ")") +
                    ": reconnecting, " + std::to_string(backoff_.attempts()) + " attempt(s) so far");
}

Frame Camera::Grab(double timeout_s) {
  PHOTOPOSE_CHECK(timeout_s > 0, "timeout_s must be > 0");
  double deadline = NowS() + timeout_s;
  if (!connected()) {
    if (lost_reason_.empty() && counts_.lost == 0) throw LinkError(Name() + " is not open");
    Reconnect(deadline);
  }
  LostIfControlLost();
  if (options_.trigger == TriggerMode::kSoftware) {
    // A frame already waiting belongs to an earlier trigger: never hand it on as this one's.
    while (ArvBuffer* stale = stream_->TryPop()) {
      ++counts_.stale_dropped;
      stream_->Push(stale);
    }
    Trigger();
  }
  ArvBuffer* buffer = nullptr;
  for (;;) {
    double left = deadline - NowS();
    buffer = stream_->Pop(static_cast<uint64_t>(std::clamp(std::min(left, kWaitSliceS), 0.001, 1.0) * 1e6));
    if (buffer != nullptr || left <= kWaitSliceS) break;
    LostIfControlLost();
  }
  Frame frame;
  if (buffer == nullptr) {
    ++counts_.grab_timeouts;
    LostIfControlLost();
    if (!GvcpAnswers(address_, Ms(options_.link_timeout_s)))
      Lost("no frame within the timeout, and no answer to a unicast discovery");
    frame.status = FrameStatus::kTimeout;
    return frame;
  }
  frame.status = StatusFromArvBuffer(arv_buffer_get_status(buffer));
  frame.frame_id = arv_buffer_get_frame_id(buffer);
  frame.timestamp_ns = static_cast<int64_t>(arv_buffer_get_system_timestamp(buffer));
  frame.device_timestamp_ns = static_cast<int64_t>(arv_buffer_get_timestamp(buffer));
  if (frame.status == FrameStatus::kOk) {
    frame.width = arv_buffer_get_image_width(buffer);
    frame.height = arv_buffer_get_image_height(buffer);
    frame.bytes_per_pixel = ARV_PIXEL_FORMAT_BIT_PER_PIXEL(arv_buffer_get_image_pixel_format(buffer)) > 8 ? 2 : 1;
    size_t size = 0;
    arv_buffer_get_image_data(buffer, &size);
    // A payload shorter than its header says is incomplete, whatever the status.
    if (arv_buffer_get_payload_type(buffer) != ARV_BUFFER_PAYLOAD_TYPE_IMAGE ||
        size < static_cast<size_t>(frame.width) * frame.height * frame.bytes_per_pixel || frame.width <= 0 ||
        frame.height <= 0)
      frame.status = FrameStatus::kIncomplete;
  }
  if (frame.status != FrameStatus::kOk) {
    if (frame.status == FrameStatus::kIncomplete) ++counts_.incomplete;
    stream_->Push(buffer);
    frame.width = frame.height = 0;
    return frame;
  }
  frame.buffer = std::make_shared<Buffer>(buffer, stream_->handle());
  ++counts_.delivered;
  frame.handed_ns = WallNs();
  return frame;
}

Stats Camera::ReadStats() const {
  Stats st = past_;
  if (stream_) st += stream_->ReadStats();
  st += counts_;
  return st;
}

void Camera::Trigger() {
  // Aravis retries an unacknowledged command for ~2.5 s and lets nobody shorten that, so the
  // trigger runs on its own thread, which keeps the device alive if it outlasts this grab.
  auto done = std::make_shared<std::promise<std::string>>();
  std::future<std::string> result = done->get_future();
  std::thread([device = device_, done] {
    try {
      device->SoftwareTrigger();
      done->set_value("");
    } catch (const LinkError& e) {
      done->set_value(e.what());
    }
  }).detach();
  auto link_timeout = std::chrono::duration<double>(options_.link_timeout_s);
  if (result.wait_for(link_timeout) != std::future_status::ready && !GvcpAnswers(address_, Ms(options_.link_timeout_s)))
    Lost("software trigger not acknowledged within link_timeout_s, and no answer to a unicast discovery");
  std::string error = result.get();  // the camera answers: Aravis's retry will get through
  if (!error.empty()) Lost(error);
}

Info Camera::ReadInfo() {
  if (!connected()) throw LinkError(Name() + " is not connected");
  Info info = device_->ReadInfo();
  info.address = address_;
  return info;
}

}  // namespace photopose::aravis

#pragma once
// The GVCP exchanges the driver does itself, not through Aravis: discovery, unicast to given
// addresses or broadcast out of one chosen interface (Aravis's own discovery broadcasts out of
// every interface), and the one-packet probe of whether a camera still answers (Aravis's own
// attempt waits out all its retries, ~2.5 s). Codec (pure, tested) and transport are split.

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace photopose::aravis {

constexpr int kGvcpPort = 3956;

// DISCOVERY_CMD with ACK required (GigE Vision 2.0 §16.1): 8 bytes, big-endian fields.
std::array<uint8_t, 8> GvcpDiscoveryCommand(uint16_t request_id);

// A camera's identity from its DISCOVERY_ACK (the bootstrap registers 0x0000..0x00F7).
struct DiscoveryAck {
  std::string address, mac, vendor, model, serial, user_name;
};

// The identity in a DISCOVERY_ACK with status success answering `request_id`; nothing for any
// other packet (another request's answer, an error status, another command, truncated).
std::optional<DiscoveryAck> ParseGvcpDiscoveryAck(const uint8_t* data, size_t size, uint16_t request_id);

// Sends a discovery to address:3956 (again after timeout_ms / 2) and waits up to timeout_ms
// for the answer.
bool GvcpAnswers(const std::string& address, int timeout_ms);

// Where discovery looks: each of `unicast` gets one DISCOVERY_CMD; with `interface_address` (a
// local IPv4 address) one DISCOVERY_CMD also goes to 255.255.255.255 out of that interface only.
struct DiscoveryScope {
  std::vector<std::string> unicast;
  std::string interface_address;
};

// The cameras that answered within timeout_ms (one entry per camera address). With a
// non-empty `serial`, returns as soon as the camera with that serial number answered.
// Throws std::invalid_argument for an interface_address no local interface has.
std::vector<DiscoveryAck> GvcpDiscover(const DiscoveryScope& scope, int timeout_ms, const std::string& serial = "");

}  // namespace photopose::aravis

#pragma once
// The one GVCP exchange the driver does itself: a unicast discovery to see whether a camera
// answers at an address before asking Aravis to open it (Aravis's own attempt waits out all
// its retries, ~2.5 s, which would make a grab overrun its timeout while a camera is down).
// Codec (pure, tested) and transport are split.

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>

namespace photopose::aravis {

constexpr int kGvcpPort = 3956;

// DISCOVERY_CMD with ACK required (GigE Vision 2.0 §16.1): 8 bytes, big-endian fields.
std::array<uint8_t, 8> GvcpDiscoveryCommand(uint16_t request_id);

// True for a DISCOVERY_ACK with status success answering `request_id`.
bool IsGvcpDiscoveryAck(const uint8_t* data, size_t size, uint16_t request_id);

// Sends one discovery to address:3956 and waits up to timeout_ms for the answer.
bool GvcpAnswers(const std::string& address, int timeout_ms);

}  // namespace photopose::aravis

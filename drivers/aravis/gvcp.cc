#include "aravis/gvcp.h"

#include <arpa/inet.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

namespace photopose::aravis {

std::array<uint8_t, 8> GvcpDiscoveryCommand(uint16_t request_id) {
  // key 0x42, flags 0x01 (acknowledge), command 0x0002, length 0, request id
  return {0x42, 0x01, 0x00, 0x02, 0x00, 0x00, static_cast<uint8_t>(request_id >> 8), static_cast<uint8_t>(request_id)};
}

bool IsGvcpDiscoveryAck(const uint8_t* d, size_t size, uint16_t request_id) {
  // status 0x0000, acknowledge 0x0003, length, ack id == request id
  return size >= 8 && d[0] == 0 && d[1] == 0 && d[2] == 0x00 && d[3] == 0x03 &&
         ((d[6] << 8) | d[7]) == request_id;
}

bool GvcpAnswers(const std::string& address, int timeout_ms) {
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) return false;
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(kGvcpPort);
  bool answered = false;
  const uint16_t id = 0x5050;
  auto command = GvcpDiscoveryCommand(id);
  // connect(): an ICMP "port unreachable" then fails the receive at once instead of timing out.
  if (inet_pton(AF_INET, address.c_str(), &to.sin_addr) == 1 &&
      connect(fd, reinterpret_cast<sockaddr*>(&to), sizeof to) == 0 &&
      send(fd, command.data(), command.size(), 0) == static_cast<ssize_t>(command.size())) {
    pollfd p{fd, POLLIN, 0};
    uint8_t reply[600];
    while (!answered && poll(&p, 1, timeout_ms) == 1) {
      ssize_t n = recv(fd, reply, sizeof reply, 0);
      if (n < 0) break;
      answered = IsGvcpDiscoveryAck(reply, static_cast<size_t>(n), id);
    }
  }
  close(fd);
  return answered;
}

}  // namespace photopose::aravis

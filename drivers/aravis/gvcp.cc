#include "aravis/gvcp.h"

#include <arpa/inet.h>
#include <ifaddrs.h>
#include <net/if.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstring>
#include <stdexcept>

namespace photopose::aravis {
namespace {

// Bootstrap register offsets in a DISCOVERY_ACK's payload (GigE Vision 2.0, table 28).
constexpr size_t kHeaderBytes = 8, kAckPayloadBytes = 0xF8;
constexpr size_t kMacOffset = 0x0A, kIpOffset = 0x24, kVendorOffset = 0x48, kModelOffset = 0x68;
constexpr size_t kSerialOffset = 0xD8, kUserNameOffset = 0xE8;

std::string FixedString(const uint8_t* p, size_t n) {
  const char* c = reinterpret_cast<const char*>(p);
  return std::string(c, strnlen(c, n));
}

uint16_t NextRequestId() {
  static std::atomic<uint16_t> id{0x5000};  // cameras may be probed from several threads
  uint16_t next = ++id;
  return next == 0 ? ++id : next;  // 0 is not a valid request id
}

int InterfaceIndex(const std::string& local_address) {
  in_addr wanted{};
  if (inet_pton(AF_INET, local_address.c_str(), &wanted) != 1)
    throw std::invalid_argument("discovery_interface must be a local IPv4 address, got '" + local_address + "'");
  ifaddrs* list = nullptr;
  if (getifaddrs(&list) != 0) throw std::invalid_argument("cannot list the network interfaces");
  int index = 0;
  for (ifaddrs* i = list; i != nullptr && index == 0; i = i->ifa_next)
    if (i->ifa_addr != nullptr && i->ifa_addr->sa_family == AF_INET &&
        reinterpret_cast<sockaddr_in*>(i->ifa_addr)->sin_addr.s_addr == wanted.s_addr)
      index = static_cast<int>(if_nametoindex(i->ifa_name));
  freeifaddrs(list);
  if (index == 0) throw std::invalid_argument("discovery_interface " + local_address + ": no local interface has this address");
  return index;
}

sockaddr_in GvcpAddress(in_addr_t address) {
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(kGvcpPort);
  to.sin_addr.s_addr = address;
  return to;
}

// The limited broadcast, forced out of one interface with IP_PKTINFO (no privilege needed,
// unlike SO_BINDTODEVICE); routing alone would pick an interface by the table.
bool SendBroadcastOutOf(int fd, int interface_index, const uint8_t* data, size_t size) {
  sockaddr_in to = GvcpAddress(htonl(INADDR_BROADCAST));
  iovec iov{const_cast<uint8_t*>(data), size};
  alignas(cmsghdr) char control[CMSG_SPACE(sizeof(in_pktinfo))] = {};
  msghdr msg{};
  msg.msg_name = &to, msg.msg_namelen = sizeof to, msg.msg_iov = &iov, msg.msg_iovlen = 1;
  msg.msg_control = control, msg.msg_controllen = sizeof control;
  cmsghdr* c = CMSG_FIRSTHDR(&msg);
  c->cmsg_level = IPPROTO_IP, c->cmsg_type = IP_PKTINFO, c->cmsg_len = CMSG_LEN(sizeof(in_pktinfo));
  in_pktinfo info{};
  info.ipi_ifindex = interface_index;
  std::memcpy(CMSG_DATA(c), &info, sizeof info);
  return sendmsg(fd, &msg, 0) == static_cast<ssize_t>(size);
}

}  // namespace

std::array<uint8_t, 8> GvcpDiscoveryCommand(uint16_t request_id) {
  // key 0x42, flags 0x01 (acknowledge), command 0x0002, length 0, request id
  return {0x42, 0x01, 0x00, 0x02, 0x00, 0x00, static_cast<uint8_t>(request_id >> 8), static_cast<uint8_t>(request_id)};
}

std::optional<DiscoveryAck> ParseGvcpDiscoveryAck(const uint8_t* d, size_t size, uint16_t request_id) {
  // status 0x0000, acknowledge 0x0003, length, ack id == request id, then the registers
  if (size < kHeaderBytes + kAckPayloadBytes || d[0] != 0 || d[1] != 0 || d[2] != 0x00 || d[3] != 0x03 ||
      ((d[4] << 8) | d[5]) < static_cast<int>(kAckPayloadBytes) || ((d[6] << 8) | d[7]) != request_id)
    return std::nullopt;
  const uint8_t* p = d + kHeaderBytes;
  DiscoveryAck ack;
  char text[INET_ADDRSTRLEN];
  inet_ntop(AF_INET, p + kIpOffset, text, sizeof text);
  ack.address = text;
  char mac[18];
  snprintf(mac, sizeof mac, "%02x:%02x:%02x:%02x:%02x:%02x", p[kMacOffset], p[kMacOffset + 1], p[kMacOffset + 2],
           p[kMacOffset + 3], p[kMacOffset + 4], p[kMacOffset + 5]);
  ack.mac = mac;
  ack.vendor = FixedString(p + kVendorOffset, 32);
  ack.model = FixedString(p + kModelOffset, 32);
  ack.serial = FixedString(p + kSerialOffset, 16);
  ack.user_name = FixedString(p + kUserNameOffset, 16);
  return ack;
}

bool GvcpAnswers(const std::string& address, int timeout_ms) {
  in_addr camera{};
  if (inet_pton(AF_INET, address.c_str(), &camera) != 1) return false;
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) return false;
  sockaddr_in to = GvcpAddress(camera.s_addr);
  // connect(): an ICMP "port unreachable" then fails the receive at once instead of timing out.
  bool answered = false, failed = connect(fd, reinterpret_cast<sockaddr*>(&to), sizeof to) != 0;
  // Sent twice, the second at half time (same request id, as GVCP retries are): one lost UDP
  // packet must not make a camera "lost".
  const uint16_t id = NextRequestId();
  auto command = GvcpDiscoveryCommand(id);
  for (int attempt = 0; attempt < 2 && !answered && !failed; ++attempt) {
    failed = send(fd, command.data(), command.size(), 0) != static_cast<ssize_t>(command.size());
    pollfd p{fd, POLLIN, 0};
    uint8_t reply[600];
    while (!answered && !failed && poll(&p, 1, (timeout_ms + 1) / 2) == 1) {
      ssize_t n = recv(fd, reply, sizeof reply, 0);
      failed = n < 0;
      if (!failed) answered = ParseGvcpDiscoveryAck(reply, static_cast<size_t>(n), id).has_value();
    }
  }
  close(fd);
  return answered;
}

std::vector<DiscoveryAck> GvcpDiscover(const DiscoveryScope& scope, int timeout_ms, const std::string& serial) {
  int interface_index = scope.interface_address.empty() ? 0 : InterfaceIndex(scope.interface_address);
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) return {};
  sockaddr_in local{};
  local.sin_family = AF_INET;
  if (interface_index != 0) inet_pton(AF_INET, scope.interface_address.c_str(), &local.sin_addr);
  const int yes = 1;
  if (bind(fd, reinterpret_cast<sockaddr*>(&local), sizeof local) != 0 ||
      (interface_index != 0 && setsockopt(fd, SOL_SOCKET, SO_BROADCAST, &yes, sizeof yes) != 0)) {
    close(fd);
    return {};
  }
  const uint16_t id = NextRequestId();
  auto command = GvcpDiscoveryCommand(id);
  for (const std::string& address : scope.unicast) {
    in_addr camera{};
    if (inet_pton(AF_INET, address.c_str(), &camera) != 1) continue;  // checked by Options
    sockaddr_in to = GvcpAddress(camera.s_addr);
    sendto(fd, command.data(), command.size(), 0, reinterpret_cast<sockaddr*>(&to), sizeof to);
  }
  if (interface_index != 0) SendBroadcastOutOf(fd, interface_index, command.data(), command.size());

  std::vector<DiscoveryAck> found;
  auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  uint8_t reply[600];
  for (;;) {
    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    pollfd p{fd, POLLIN, 0};
    if (left.count() <= 0 || poll(&p, 1, static_cast<int>(left.count())) != 1) break;
    ssize_t n = recv(fd, reply, sizeof reply, 0);
    if (n < 0) continue;  // e.g. an ICMP error from one of the addresses
    auto ack = ParseGvcpDiscoveryAck(reply, static_cast<size_t>(n), id);
    if (!ack) continue;
    bool seen = false;
    for (const auto& f : found) seen = seen || f.address == ack->address;
    if (!seen) found.push_back(*ack);
    if (!serial.empty() && ack->serial == serial) break;
  }
  close(fd);
  return found;
}

}  // namespace photopose::aravis

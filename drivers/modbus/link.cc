#include "modbus/link.h"

#include <arpa/inet.h>
#include <errno.h>
#include <modbus.h>
#include <netinet/in.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <sstream>

#include "common/check.h"

namespace photopose::modbus {

namespace {

std::string Where(const std::string& host, int port) { return host + ":" + std::to_string(port); }

void CheckRange(int address, int count, int max_count, int limit = 65536) {
  PHOTOPOSE_CHECK(count >= 1 && count <= max_count, "register count ", count, " is outside 1..", max_count);
  PHOTOPOSE_CHECK(address >= 0 && address + count <= limit, "registers ", address, "..", address + count - 1,
                  " are outside 0..", limit - 1);
}

}  // namespace

std::string ErrorText(int errnum) { return modbus_strerror(errnum); }

bool LinkError::is_exception_reply() const { return errnum_ >= EMBXILFUN && errnum_ <= EMBXGTAR; }

void ClientOptions::Check() const {
  PHOTOPOSE_CHECK(!host.empty(), "Modbus host is empty");
  PHOTOPOSE_CHECK(port >= 1 && port <= 65535, "Modbus port ", port, " is outside 1..65535");
  PHOTOPOSE_CHECK(unit >= 0 && unit <= 255, "Modbus unit ", unit, " is outside 0..255");
  PHOTOPOSE_CHECK(std::isfinite(timeout_s) && timeout_s > 0 && timeout_s <= 60, "Modbus timeout ", timeout_s,
                  " s is outside (0, 60]");
}

Client::Client(const ClientOptions& options) : options_(options) { options_.Check(); }

Client::~Client() { Close(); }

void Client::Close() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (ctx_) {
    modbus_close(ctx_);
    modbus_free(ctx_);
    ctx_ = nullptr;
  }
  connected_ = false;
}

void Client::Fail(const std::string& request) {
  const int errnum = errno;
  LinkError error(errnum, request + " at " + Where(options_.host, options_.port) + " unit " +
                              std::to_string(options_.unit) + ": " + ErrorText(errnum));
  // After a timeout or a garbled reply the stream may hold a late answer that would be taken
  // for the next one: only an exception reply leaves the connection usable.
  if (!error.is_exception_reply() && ctx_) {
    modbus_close(ctx_);
    connected_ = false;
  }
  throw error;
}

void Client::Connect() {
  Close();
  std::lock_guard<std::mutex> lock(mutex_);
  ctx_ = modbus_new_tcp_pi(options_.host.c_str(), std::to_string(options_.port).c_str());
  if (!ctx_) Fail("connect");
  const double whole = std::floor(options_.timeout_s);
  const auto sec = static_cast<uint32_t>(whole);
  const auto usec = static_cast<uint32_t>(std::lround((options_.timeout_s - whole) * 1e6));
  modbus_set_response_timeout(ctx_, sec, std::min<uint32_t>(usec, 999999));
  modbus_set_byte_timeout(ctx_, sec, std::min<uint32_t>(usec, 999999));
  modbus_set_slave(ctx_, options_.unit);
  if (modbus_connect(ctx_) != 0) Fail("connect");
  connected_ = true;
}

std::vector<uint16_t> Client::ReadHolding(int address, int count) {
  CheckRange(address, count, kMaxReadRegisters);
  std::lock_guard<std::mutex> lock(mutex_);
  std::ostringstream request;
  request << "read_holding(address=" << address << ", count=" << count << ")";
  if (!connected_) {
    errno = ENOTCONN;
    Fail(request.str());
  }
  std::vector<uint16_t> values(count);
  if (modbus_read_registers(ctx_, address, count, values.data()) != count) Fail(request.str());
  return values;
}

void Client::WriteHolding(int address, const std::vector<uint16_t>& values) {
  CheckRange(address, static_cast<int>(values.size()), kMaxWriteRegisters);
  std::lock_guard<std::mutex> lock(mutex_);
  std::ostringstream request;
  request << "write_holding(address=" << address << ", count=" << values.size() << ")";
  if (!connected_) {
    errno = ENOTCONN;
    Fail(request.str());
  }
  const int n = static_cast<int>(values.size());
  if (modbus_write_registers(ctx_, address, n, values.data()) != n) Fail(request.str());
}

void ServerOptions::Check() const {
  PHOTOPOSE_CHECK(!host.empty(), "Modbus server host is empty");
  PHOTOPOSE_CHECK(port >= 0 && port <= 65535, "Modbus server port ", port, " is outside 0..65535");
  PHOTOPOSE_CHECK(registers >= 1 && registers <= 65536, "register count ", registers, " is outside 1..65536");
  PHOTOPOSE_CHECK(max_clients >= 1 && max_clients <= 64, "max_clients ", max_clients, " is outside 1..64");
}

Server::Server(const ServerOptions& options) : options_(options) {
  options_.Check();
  mapping_ = modbus_mapping_new(0, 0, options_.registers, 0);
  if (!mapping_) throw std::bad_alloc();
}

Server::~Server() {
  Stop();
  modbus_mapping_free(mapping_);
}

void Server::Start() {
  PHOTOPOSE_CHECK(!running(), "the Modbus server is already running");
  const std::string where = Where(options_.host, options_.port);
  ctx_ = modbus_new_tcp_pi(options_.host.c_str(), std::to_string(options_.port).c_str());
  if (!ctx_) throw LinkError(errno, "listen on " + where + ": " + ErrorText(errno));
  // modbus_receive waits this long for the rest of a started request, holding up the other
  // clients served by the same thread; a PLC sends a request in one segment.
  modbus_set_byte_timeout(ctx_, 0, 200000);
  listen_fd_ = modbus_tcp_pi_listen(ctx_, options_.max_clients);
  if (listen_fd_ < 0 || pipe(wake_) != 0) {
    const int errnum = errno;
    Stop();
    throw LinkError(errnum, "listen on " + where + ": " + ErrorText(errnum));
  }
  sockaddr_storage addr{};
  socklen_t len = sizeof(addr);
  getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&addr), &len);
  port_ = addr.ss_family == AF_INET6 ? ntohs(reinterpret_cast<sockaddr_in6*>(&addr)->sin6_port)
                                     : ntohs(reinterpret_cast<sockaddr_in*>(&addr)->sin_port);
  thread_ = std::thread([this] { Serve(); });
}

void Server::Serve() {
  std::vector<int> clients;
  std::vector<uint8_t> query(MODBUS_TCP_MAX_ADU_LENGTH);
  for (;;) {
    fd_set readable;
    FD_ZERO(&readable);
    FD_SET(listen_fd_, &readable);
    FD_SET(wake_[0], &readable);
    int top = std::max(listen_fd_, wake_[0]);
    for (int fd : clients) {
      FD_SET(fd, &readable);
      top = std::max(top, fd);
    }
    if (select(top + 1, &readable, nullptr, nullptr, nullptr) < 0) {
      if (errno == EINTR) continue;
      break;
    }
    if (FD_ISSET(wake_[0], &readable)) break;
    if (FD_ISSET(listen_fd_, &readable)) {
      const int fd = accept(listen_fd_, nullptr, nullptr);
      if (fd >= 0 && static_cast<int>(clients.size()) < options_.max_clients) {
        clients.push_back(fd);
      } else if (fd >= 0) {
        close(fd);
      }
    }
    for (auto it = clients.begin(); it != clients.end();) {
      if (!FD_ISSET(*it, &readable)) {
        ++it;
        continue;
      }
      modbus_set_socket(ctx_, *it);
      const int n = modbus_receive(ctx_, query.data());
      bool keep = n >= 0;
      if (n > 0) {
        std::lock_guard<std::mutex> lock(mutex_);
        ++requests_;  // before the reply, so a client that has its answer sees the count
        keep = modbus_reply(ctx_, query.data(), n, mapping_) >= 0;
      }
      if (keep) {
        ++it;
      } else {
        close(*it);
        it = clients.erase(it);
      }
    }
    clients_ = static_cast<int>(clients.size());
  }
  for (int fd : clients) close(fd);
  clients_ = 0;
}

void Server::Stop() {
  if (thread_.joinable()) {
    const char byte = 1;
    [[maybe_unused]] const ssize_t n = write(wake_[1], &byte, 1);
    thread_.join();
  }
  for (int& fd : wake_) {
    if (fd >= 0) close(fd);
    fd = -1;
  }
  if (listen_fd_ >= 0) close(listen_fd_);
  listen_fd_ = -1;
  if (ctx_) {
    modbus_set_socket(ctx_, -1);
    modbus_free(ctx_);
    ctx_ = nullptr;
  }
}

std::vector<uint16_t> Server::Read(int address, int count) const {
  CheckRange(address, count, options_.registers, options_.registers);
  std::lock_guard<std::mutex> lock(mutex_);
  return std::vector<uint16_t>(mapping_->tab_registers + address, mapping_->tab_registers + address + count);
}

void Server::Write(int address, const std::vector<uint16_t>& values) {
  CheckRange(address, static_cast<int>(values.size()), options_.registers, options_.registers);
  std::lock_guard<std::mutex> lock(mutex_);
  std::copy(values.begin(), values.end(), mapping_->tab_registers + address);
}

}  // namespace photopose::modbus

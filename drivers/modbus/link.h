#pragma once
// Modbus TCP client and server on libmodbus. Raw 16-bit holding registers only: word order
// and scaling are the caller's (daemon/photopose/drivers/modbus.py), because libmodbus
// 3.1.6's modbus_set_float_* helpers pair their names with the wrong byte orders.
//
// A failed request throws LinkError carrying errno (a libmodbus EMBX* code for a Modbus
// exception reply, an OS errno for a transport fault) and a message naming the request.

#include <atomic>
#include <cstdint>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

struct _modbus;
struct _modbus_mapping_t;

namespace photopose::modbus {

class LinkError : public std::runtime_error {
 public:
  LinkError(int errnum, const std::string& message) : std::runtime_error(message), errnum_(errnum) {}
  int errnum() const { return errnum_; }
  // True for a Modbus exception reply (illegal address, ...): the link itself is fine.
  bool is_exception_reply() const;

 private:
  int errnum_;
};

// libmodbus's text for errno values, including its own EMBX* codes.
std::string ErrorText(int errnum);

struct ClientOptions {
  std::string host = "127.0.0.1";
  int port = 502;
  int unit = 1;
  double timeout_s = 1.0;  // response timeout, also bounds connect()
  void Check() const;
};

// Protocol limits of function codes 3 and 16.
constexpr int kMaxReadRegisters = 125;
constexpr int kMaxWriteRegisters = 123;

class Client {
 public:
  explicit Client(const ClientOptions& options);
  ~Client();
  Client(const Client&) = delete;
  Client& operator=(const Client&) = delete;

  void Connect();  // throws LinkError; a connected client is closed first
  void Close();
  bool connected() const { return connected_; }
  const ClientOptions& options() const { return options_; }

  std::vector<uint16_t> ReadHolding(int address, int count);
  void WriteHolding(int address, const std::vector<uint16_t>& values);

 private:
  [[noreturn]] void Fail(const std::string& request);

  ClientOptions options_;
  _modbus* ctx_ = nullptr;
  std::atomic<bool> connected_{false};  // read without the mutex (status queries)
  std::mutex mutex_;
};

struct ServerOptions {
  std::string host = "127.0.0.1";
  int port = 502;            // 0: any free port, see Server::port()
  int registers = 1000;      // holding registers 0 .. registers-1
  int max_clients = 4;
  void Check() const;
};

// Serves holding registers to Modbus TCP clients from a background thread (for cells where
// the PLC polls the PC). The register image is shared with the owner under a mutex, so a
// request never sees a half-done Write() of several registers.
class Server {
 public:
  explicit Server(const ServerOptions& options);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  void Start();  // binds and listens (throws LinkError), then serves in a thread
  void Stop();   // closes every connection and joins the thread
  bool running() const { return thread_.joinable(); }
  int port() const { return port_; }

  std::vector<uint16_t> Read(int address, int count) const;
  void Write(int address, const std::vector<uint16_t>& values);
  uint64_t requests() const { return requests_; }
  int clients() const { return clients_; }

 private:
  void Serve();

  ServerOptions options_;
  _modbus* ctx_ = nullptr;
  _modbus_mapping_t* mapping_ = nullptr;
  int listen_fd_ = -1;
  int port_ = 0;
  int wake_[2] = {-1, -1};  // a pipe that wakes the serving thread on Stop()
  mutable std::mutex mutex_;
  std::thread thread_;
  std::atomic<uint64_t> requests_{0};
  std::atomic<int> clients_{0};
};

}  // namespace photopose::modbus

"""Server mode (`[plc] mode = "server"`): for cells where the PLC polls the PC. The daemon
serves the register map of docs/plc-interface.md from its own Modbus TCP server; the PLC,
a Modbus client, writes the command block and reads the result block.

`ServedRegisters` gives the daemon the interface of ModbusClient (connect, close,
read_holding, write_holding) over the server's register image, so the handshake, the
exactly-once answers and the heartbeat are the same code in both modes. Its calls copy
registers under the server's lock and never block on the network (`local = True`: the
daemon calls them on its loop, without a thread hop). A block write is atomic for the PLC:
it reads all of it or none of it.
"""

from __future__ import annotations

from photopose.daemon.registers import COMMAND_LEN, RESULT_LEN
from photopose.drivers.modbus import ModbusServer


class ServedRegisters:
    local = True

    def __init__(self, bind: str, port: int, command_base: int, result_base: int, max_clients: int = 4):
        self.bind = bind
        # exactly the registers the map uses, from 0: a PLC reading beyond gets "illegal address"
        registers = max(command_base + COMMAND_LEN, result_base + RESULT_LEN)
        self.server = ModbusServer(bind, port, registers=registers, max_clients=max_clients)

    def connect(self) -> None:
        """Listens (ModbusError if the address is taken or not ours); the image is kept
        across a close() and connect()."""
        if not self.server.running:
            self.server.start()

    def close(self) -> None:
        self.server.stop()

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def clients(self) -> int:
        """PLC connections open now."""
        return self.server.clients

    def read_holding(self, addr: int, count: int) -> list[int]:
        return self.server.read_holding(addr, count)

    def write_holding(self, addr: int, values) -> None:
        self.server.write_holding(addr, values)

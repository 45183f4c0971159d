"""Modbus round trips on loopback: what one PLC poll and one daemon answer cost.

Per iteration, as the daemon does it (issue 7): read the 14-register command block, then
answer with the 33 data registers and the final 2-register (status + id) write. Measured
for photopose's libmodbus client and, as the peer, pymodbus's synchronous client, each
against two servers: the pymodbus mock PLC (a separate process, as a PLC is) and
photopose's libmodbus server (in-process thread). Times in µs, median / p99 / max.

Usage: bench/bench_modbus.py [--n 1000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
from pymodbus.client import ModbusTcpClient

from photopose.drivers.modbus import ModbusClient, ModbusServer, pack_float32


class _Pymodbus:
    def __init__(self, port):
        self.c = ModbusTcpClient("127.0.0.1", port=port, timeout=1)
        self.c.connect()

    def read_holding(self, addr, count):
        return self.c.read_holding_registers(addr, count=count, device_id=1).registers

    def write_holding(self, addr, values):
        self.c.write_registers(addr, values, device_id=1)

    def close(self):
        self.c.close()


def run(client, n):
    data = pack_float32(np.arange(16.0), "ABCD")[:32] + [20]
    t = np.empty((n, 3))
    for i in range(n):
        t0 = time.perf_counter()
        client.read_holding(0, 14)
        t1 = time.perf_counter()
        client.write_holding(104, data)
        t2 = time.perf_counter()
        client.write_holding(100, [3, i & 0xFFFF])
        t3 = time.perf_counter()
        t[i] = (t1 - t0, t2 - t1, t3 - t0)
    return t * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000)
    n = ap.parse_args().n
    proc = subprocess.Popen([sys.executable, "-m", "photopose_mocks.plc", "--port", "0", "--quiet"],
                            stdout=subprocess.PIPE, text=True)
    try:
        mock_port = int(json.loads(proc.stdout.readline())["listening"].rsplit(":", 1)[1])
        rows = []
        with ModbusServer(port=0, registers=200) as server:
            for server_name, port in (("pymodbus mock PLC", mock_port), ("libmodbus server", server.port)):
                for client_name, make in (("photopose (libmodbus)", lambda p: ModbusClient("127.0.0.1", p).__enter__()),
                                          ("pymodbus sync", _Pymodbus)):
                    client = make(port)
                    try:
                        run(client, 50)  # warm-up
                        rows.append((server_name, client_name, run(client, n)))
                    finally:
                        client.close()
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    print(f"Modbus TCP on 127.0.0.1, {n} iterations each; µs median / p99 / max")
    print(f"{'server':<20} {'client':<24} {'read 14':>22} {'write 33':>22} {'poll+answer':>22}")
    for server_name, client_name, t in rows:
        cells = [f"{np.median(c):6.0f} /{np.percentile(c, 99):6.0f} /{c.max():6.0f}" for c in t.T]
        print(f"{server_name:<20} {client_name:<24} " + " ".join(f"{c:>22}" for c in cells))
    for server_name in ("pymodbus mock PLC", "libmodbus server"):
        ours, peer = (np.median(t[:, 2]) for s, _, t in rows if s == server_name)
        print(f"{server_name}: pymodbus / photopose median poll+answer = {peer / ours:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Device drivers of the cell: camera, laser tracker, PLC link (Modbus).

Each driver is a pure codec (bytes <-> messages) plus a transport, behind a small interface
the daemon depends on; mocks speaking the same wire protocols live in photopose_mocks.
"""

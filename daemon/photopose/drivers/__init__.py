"""Drivers for the devices of the cell: the camera (camera.py), the laser tracker
(tracker.py) and the PLC link (modbus.py). Each sits behind a small interface the daemon
depends on, so a mock or a recorded session can stand in for the device."""

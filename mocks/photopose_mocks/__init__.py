"""Mocks of the cell: renderer, mock camera, mock tracker, mock PLC. They speak the real
protocols so the daemon and drivers can be tested without hardware."""

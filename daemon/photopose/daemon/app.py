"""Builds the daemon from a validated config with the real drivers, and runs it until
SIGTERM or SIGINT."""

from __future__ import annotations

import asyncio
import logging
import signal

from photopose.daemon.config import Config, ConfigError
from photopose.daemon.diagnostics import Diagnostics
from photopose.daemon.measure import Gate, Measurer
from photopose.daemon.registers import ErrorCode, Header, RegisterMap, Status
from photopose.daemon.service import Daemon, Settings

log = logging.getLogger("photopose.daemon")


def camera_settings(cam: dict) -> dict:
    return dict(cam["settings"], **({"glob": cam["path"]} if cam["driver"] == "files" else {}))


def open_camera(driver: str, calibration, settings: dict):
    """The configured frame source (not yet opened); ValueError names a bad setting. "mock"
    is the simulated cell rendering the calibration's field (photopose.daemon.simcamera)."""
    if driver == "mock":
        from photopose.daemon.simcamera import SimulatedCamera

        return SimulatedCamera(calibration, **settings)
    from photopose.drivers.camera import open_source

    return open_source(driver, **settings)


def _served(p: dict):
    from photopose.daemon.served import ServedRegisters

    return ServedRegisters(p["bind"], p["port"], p["command_base"], p["result_base"])


def build(config: Config, *, plc=None, source=None) -> Daemon:
    """The daemon of a config; `plc` and `source` replace the configured drivers (the demo
    shares its mock camera with the simulated robot)."""
    from photopose.drivers.modbus import ModbusClient

    p = config.plc
    if plc is None and p["mode"] == "server":
        plc = _served(p)
    elif plc is None:
        plc = ModbusClient(p["host"], port=p["port"], unit=p["unit"], timeout_s=p["timeout_ms"] / 1e3)
    if source is None:
        source = open_camera(config.camera["driver"], config.calibration["loaded"], camera_settings(config.camera))
    diag = config.diagnostics
    diagnostics = Diagnostics(diag["dir"], int(diag["max_mb"] * 1e6)) if diag["dir"] else None
    st = config.status
    status_addr = (st["host"], st["port"]) if st["enabled"] else None
    tracker = None
    if config.tracker["enabled"]:
        from photopose.drivers.tracker import open_tracker

        tracker = open_tracker(config.tracker["kind"], **config.tracker["settings"])
    return Daemon(Settings.from_config(config), plc, source, Measurer(config.calibration["loaded"], Gate.from_config(config)),
                  diagnostics, status_addr, tracker)


def _valid_plc(error: ConfigError, mode: str) -> dict | None:
    """The `[plc]` section of a bad config when it is valid and in `mode`, else None."""
    plc = error.sections.get("plc")
    if plc is None or plc.get("mode") != mode or any(key.startswith("plc.") for key, _, _ in error.errors):
        return None
    return plc


def report_config_fault(error: ConfigError) -> bool:
    """Client mode, `[plc]` valid: tells the PLC that the configuration is bad (status fault,
    error 5, no ready). Best effort, one attempt. Server mode: see build_config_fault."""
    text_plc = _valid_plc(error, "client")
    if text_plc is None:
        return False
    from photopose.drivers.modbus import ModbusClient, ModbusError

    try:
        regmap = RegisterMap.from_plc(text_plc)
        client = ModbusClient(text_plc["host"], port=text_plc["port"], unit=text_plc["unit"], timeout_s=1.0)
        client.connect()
        try:
            ack = client.read_holding(regmap.header_addr, 4)[1]
            client.write_holding(regmap.header_addr, regmap.encode_header(Header(Status.FAULT, ack, ErrorCode.CONFIGURATION, 0)))
        finally:
            client.close()
        return True
    except (ModbusError, OSError, ValueError) as e:
        log.warning("could not report the configuration fault to the PLC: %s", e)
        return False


def build_config_fault(error: ConfigError) -> Daemon | None:
    """Server mode, `[plc]` valid, another section bad: a daemon serving the register map only
    to say so (fault, error 5, every request answered with 5 and the reason logged), since a
    PLC finding no server could not read why. None otherwise."""
    p = _valid_plc(error, "server")
    if p is None:
        return None
    settings = Settings(RegisterMap.from_plc(p), p["poll_ms"] / 1e3)
    return Daemon(settings, _served(p), source=None, measurer=None, config_error=str(error))


async def serve(daemon: Daemon) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        log.info("photopose daemon starting (%s mode)", daemon.s.mode, extra={"event": "start"})
        await daemon.run(stop)
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)

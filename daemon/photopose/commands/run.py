"""`photopose run --config cell.toml`: the daemon on the cell PC (docs/daemon.md,
docs/plc-interface.md). Exit 0 after SIGTERM/SIGINT, 2 for a bad configuration (every
problem listed; the PLC is told error 5 when its own settings are valid: in server mode the
daemon serves that fault until stopped, then exits 2)."""

from __future__ import annotations

import asyncio
import logging

log = logging.getLogger("photopose.daemon")


def register(sub) -> None:
    p = sub.add_parser("run", help="run the cell daemon: answer the PLC's measurement requests over Modbus")
    p.add_argument("--config", required=True, metavar="CELL.toml", help="the daemon's configuration file")
    p.add_argument("--check", action="store_true", help="only validate the configuration and the calibration files")
    p.set_defaults(func=run)


def run(args) -> int:
    from photopose.daemon import app, config, logs
    from photopose.daemon.config import ConfigError

    try:
        cfg = config.load(args.config)
    except ConfigError as e:
        logs.setup()
        fault = None if args.check else app.build_config_fault(e)
        if fault is not None:
            log.error("%s; serving fault and error 5 to the PLC until stopped", e, extra={"event": "config_error"})
            asyncio.run(app.serve(fault))
        elif not args.check:
            app.report_config_fault(e)
        raise
    if args.check:
        print(f"{args.config}: configuration and calibration files are valid")
        return 0
    lg = cfg.logging
    logs.setup(lg["level"], lg["json"], lg["file"])
    asyncio.run(app.serve(app.build(cfg)))
    return 0

"""`photopose status [--config cell.toml | --url URL] [--json]`: the running daemon's state,
from its status endpoint on 127.0.0.1. Exit 0 when it answers and is ready, 1 when it
answers with a fault or not ready, 2 when no daemon answers."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

from photopose.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("status", help="show the running daemon's status")
    p.add_argument("--config", metavar="CELL.toml", help="the daemon's configuration (for its status port)")
    p.add_argument("--url", help="status endpoint, default http://127.0.0.1:8470 or the config's [status]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from photopose.cli import emit

    url = args.url
    if url is None:
        host, port = "127.0.0.1", 8470
        if args.config:
            st = _status_section(args.config)
            host, port = st["host"], st["port"]
        url = f"http://{host}:{port}"
    try:
        with urllib.request.urlopen(url.rstrip("/") + "/status.json", timeout=3) as r:
            snap = json.load(r)
    except (urllib.error.URLError, OSError, ValueError) as e:
        raise InputError(url, f"no photopose daemon answers: {getattr(e, 'reason', e)}") from None
    last = snap.get("last") or {}
    lat = snap.get("latency_ms", {})
    if snap.get("plc_clients") is None:
        plc = f"PLC link {'up' if snap['plc_connected'] else 'DOWN'}"
    else:  # server mode: the PLC connects to the daemon
        plc = f"PLC server {'listening' if snap['plc_connected'] else 'NOT listening'} with {snap['plc_clients']} PLC connection(s)"
    lines = [f"photopose daemon at {url}: {', '.join(snap['status']) or 'not ready'} (status 0x{snap['status_bits']:02x}), "
             f"error {snap['error']} {snap['error_name']}",
             f"  mode {snap['mode']}, {plc}, camera {'ok' if snap['camera_ok'] else 'FAULT'}, "
             f"acknowledged id {snap['ack_id']}, uptime {snap['uptime_s']:.0f} s",
             f"  answers {snap['counters']}",
             "  latency " + (", ".join(f"{k} {v:.1f} ms" for k, v in lat.items() if k != "n") + f" over {lat.get('n', 0)}" if lat.get("n") else "—")]
    if last:
        pose = ", ".join("—" if v is None else f"{v:.4f}" for v in last["pose"])
        lines.append(f"  last request {last['request_id']}: " + ("ok" if last["ok"] else f"error {last['error']} ({last['reason']})")
                     + f", pose ({pose})")
    emit(args, snap, "\n".join(lines))
    return 0 if "ready" in snap["status"] and snap["error"] == 0 else 1


def _status_section(path: str) -> dict:
    from photopose.daemon.config import ConfigError, parse

    try:
        with open(path, encoding="utf-8") as f:
            return parse(f.read(), path).status
    except OSError as e:
        raise InputError(path, f"cannot read: {e}") from None
    except ConfigError as e:
        if e.sections.get("status") and not any(k.startswith("status.") for k, _, _ in e.errors):
            return e.sections["status"]
        raise

"""The read-only status page on 127.0.0.1: `/` (HTML, refreshes itself), `/status.json`
(what `photopose status` reads) and `/frame.png` (the last frame, detected targets drawn).
A minimal HTTP/1.0 server on asyncio: GET and HEAD only, nothing on the page changes state."""

from __future__ import annotations

import asyncio
import html
import json
import logging
import math

import numpy as np

log = logging.getLogger("photopose.daemon")


def frame_png(last_frame, max_width: int = 960) -> bytes | None:
    """The frame scaled to max_width, coded targets green with their id, plain dots yellow."""
    import cv2

    if last_frame is None:
        return None
    image, det, _ = last_frame
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    scale = min(1.0, max_width / image.shape[1])
    small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else image
    bgr = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    if det is not None:
        for tid, (x, y) in zip(np.asarray(det.ids), np.asarray(det.xy)):
            c = (int(round(x * scale)), int(round(y * scale)))
            if tid >= 0:
                cv2.circle(bgr, c, 7, (0, 220, 0), 1, cv2.LINE_AA)
                cv2.putText(bgr, str(int(tid)), (c[0] + 8, c[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 220, 0), 1, cv2.LINE_AA)
            else:
                cv2.circle(bgr, c, 4, (0, 200, 255), 1, cv2.LINE_AA)
    ok, data = cv2.imencode(".png", bgr)
    return data.tobytes() if ok else None


def latency_svg(latencies_ms, width: int = 640, height: int = 180) -> str:
    """Latency per answer (ms) as a line, with the p99 as a dashed line."""
    lat = np.asarray(list(latencies_ms), dtype=float)
    if lat.size < 2:
        return f'<svg width="{width}" height="{height}"><text x="10" y="20">no answers yet</text></svg>'
    top = max(1.0, float(lat.max()) * 1.1)
    pad = 36
    xs = pad + np.arange(lat.size) * (width - pad - 5) / (lat.size - 1)
    ys = height - 20 - lat / top * (height - 30)
    pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys))
    p99 = float(np.percentile(lat, 99))
    y99 = height - 20 - p99 / top * (height - 30)
    ticks = "".join(f'<text x="2" y="{height - 20 - v / top * (height - 30) + 4:.1f}" font-size="10">{v:.0f}</text>'
                    for v in np.linspace(0, top, 5)[:-1])
    return (f'<svg width="{width}" height="{height}" xmlns="http://www.w3.org/2000/svg" style="background:#fafafa">'
            f'<polyline fill="none" stroke="#1f77b4" stroke-width="1" points="{pts}"/>'
            f'<line x1="{pad}" x2="{width - 5}" y1="{y99:.1f}" y2="{y99:.1f}" stroke="#d62728" stroke-dasharray="4 3"/>'
            f'<text x="{width - 120}" y="{max(12, y99 - 4):.1f}" font-size="11" fill="#d62728">p99 {p99:.1f} ms</text>'
            f'{ticks}<text x="{pad}" y="{height - 4}" font-size="10">last {lat.size} answers, latency ms (request seen → result written)</text></svg>')


def _fmt(v, digits=4):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{digits}f}" if isinstance(v, float) else html.escape(str(v))


def page_html(snap: dict, latencies_ms) -> str:
    last = snap.get("last") or {}
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in [
        ("status", html.escape(", ".join(snap["status"]) or "—") + f" (0x{snap['status_bits']:02x})"),
        ("error", f"{snap['error']} {html.escape(snap['error_name'])}"),
        ("acknowledged id", snap["ack_id"]), ("mode", html.escape(snap["mode"])),
        ("PLC link", "up" if snap["plc_connected"] else "DOWN"), ("camera", "ok" if snap["camera_ok"] else "FAULT"),
        ("uptime", f"{snap['uptime_s']:.0f} s"),
        ("answers", html.escape(json.dumps(snap["counters"]))),
        ("latency", html.escape(", ".join(f"{k} {v:.1f} ms" if k != "n" else f"n {v}" for k, v in snap["latency_ms"].items()))),
    ])
    names = ("x mm", "y mm", "z mm", "ω deg", "φ deg", "κ deg")
    pose = last.get("pose") or [None] * 6
    corr = last.get("correction") or [None] * 6
    pose_rows = "".join(f"<tr><th>{n}</th><td>{_fmt(p)}</td><td>{_fmt(c)}</td></tr>" for n, p, c in zip(names, pose, corr))
    quality = (f"request {last.get('request_id', '—')}: " + ("ok" if last.get("ok") else f"error {last.get('error')} {html.escape(str(last.get('reason', '')))}")
               + f" — RMS {_fmt(last.get('rms_px'), 3)} px, {last.get('n_points', '—')} points, "
               f"σ xyz {', '.join(_fmt(s) for s in (last.get('sigma_xyz_mm') or []))} mm, latency {_fmt(last.get('latency_ms'), 1)} ms") if last else "no answer yet"
    return f"""<!doctype html><html><head><meta charset="utf-8"><meta http-equiv="refresh" content="2">
<title>photopose</title><style>body{{font-family:sans-serif;margin:1em}} table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:2px 8px;text-align:left}} td{{font-family:monospace}} .row{{display:flex;gap:2em;flex-wrap:wrap}}</style></head>
<body><h1>photopose daemon</h1><div class="row"><div><h2>State</h2><table>{rows}</table></div>
<div><h2>Last pose (W_from_M) and correction</h2><table><tr><th></th><th>measured</th><th>correction</th></tr>{pose_rows}</table>
<p>{quality}</p></div></div>
<h2>Latency</h2>{latency_svg(latencies_ms)}
<h2>Last frame</h2><img src="/frame.png" alt="no frame yet" style="max-width:100%;border:1px solid #ccc">
</body></html>"""


class StatusServer:
    def __init__(self, daemon, host: str = "127.0.0.1", port: int = 8470):
        self.daemon, self.host, self.port = daemon, host, port
        self.server: asyncio.base_events.Server | None = None

    async def start(self) -> int:
        self.server = await asyncio.start_server(self._handle, self.host, self.port)
        self.port = self.server.sockets[0].getsockname()[1]
        log.info("status page on http://%s:%d/", self.host, self.port, extra={"event": "status_page", "port": self.port})
        return self.port

    async def close(self) -> None:
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            async with asyncio.timeout(5.0):  # not wait_for: see photopose.daemon.service
                head = await reader.readuntil(b"\r\n\r\n")
            method, target, _ = head.split(b"\r\n", 1)[0].decode("latin-1").split(" ", 2)
            code, ctype, body = await self._route(method, target.split("?", 1)[0])
            writer.write(f"HTTP/1.0 {code}\r\nContent-Type: {ctype}\r\nContent-Length: {len(body)}\r\n"
                         "Cache-Control: no-store\r\nConnection: close\r\n\r\n".encode())
            if method != "HEAD":
                writer.write(body)
            await writer.drain()
        except (asyncio.TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError, ConnectionError):
            pass
        finally:
            writer.close()
            try:
                await writer.wait_closed()
            except ConnectionError:
                pass

    async def _route(self, method: str, path: str) -> tuple[str, str, bytes]:
        if method not in ("GET", "HEAD"):
            return "405 Method Not Allowed", "text/plain", b"read-only\n"
        d = self.daemon
        if path == "/status.json":
            return "200 OK", "application/json", json.dumps(d.snapshot(), allow_nan=False).encode()
        if path == "/":
            return "200 OK", "text/html; charset=utf-8", page_html(d.snapshot(), d.latency_ms).encode()
        if path == "/frame.png":
            png = await asyncio.get_running_loop().run_in_executor(d.aux_exec, frame_png, d.last_frame)
            return ("200 OK", "image/png", png) if png else ("404 Not Found", "text/plain", b"no frame yet\n")
        return "404 Not Found", "text/plain", b"not found\n"


"""End to end: the daemon against the mock PLC over Modbus TCP, frames rendered from where
the simulated robot put the camera, the hand-eye transform calibrated by `photopose handeye`
from a rendered station and tracker-noisy control points. Answers are poses within the
calibration's accuracy; each fault leads to the documented status and error code; the
`photopose run` process stops cleanly on SIGTERM; a bad config exits 2 and tells the PLC."""

from __future__ import annotations

import asyncio
import json
import math
import signal
import sys
import urllib.request

import numpy as np
import pytest

import daemon_fakes as fakes
from photopose import Pose
from photopose.daemon import app, config
from photopose.daemon.registers import ErrorCode, Status
from photopose.drivers.camera import CameraError, open_source
from photopose.io import read_pose_json
from photopose.pipeline import correction
from photopose_mocks.cell import cell_toml, sim_cell, write_calibration
from photopose_mocks.plc import MockPlc
from photopose_mocks.scenes import look_at
from test_daemon_loop import until

# The answer must be as good as the calibration allows. Against the "floor" of issue 5 (the
# true camera pose through the calibrated hand-eye transform, i.e. an exact resection): the
# resection of a 5 MP frame at ~1.1 m adds about 0.01 mm and 0.0005°. Against the truth, the
# hand-eye calibration from four stations with the tracker's noise adds about 0.04 mm and 0.015°.
FLOOR_TOL_MM, FLOOR_TOL_DEG = 0.03, 0.002
TRUTH_TOL_MM, TRUTH_TOL_DEG = 0.08, 0.03


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    directory = tmp_path_factory.mktemp("cell")
    c = sim_cell(seed=5, n_waypoints=3, n_stations=4)
    return c, write_calibration(c, str(directory / "cal"), seed=5), directory


class UnpluggableSource:
    """The mock camera behind a switch: `gone` makes it fail as a pulled cable does."""

    def __init__(self, source):
        self.source, self.gone = source, False

    def open(self):
        if self.gone:
            raise CameraError("no camera at 127.0.0.9")
        self.source.open()

    def close(self):
        self.source.close()

    def grab(self, timeout_s=1.0):
        if self.gone:
            raise CameraError("camera lost")
        return self.source.grab(timeout_s=timeout_s)

    def set_pose(self, pose):
        self.source.set_pose(pose)


def differ(a: Pose, b: Pose) -> tuple[float, float]:
    """Distance (mm) and angle (deg) between two poses."""
    d = correction(a, b, 0, 0)
    return d.distance_mm, d.angle_deg


def get(url: str):
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.status, r.headers["Content-Type"], r.read()


def test_cell_answers_and_faults(cell, tmp_path, arun):
    c, paths, _ = cell
    diag = tmp_path / "failed"
    M_from_P = read_pose_json(paths["handeye"])

    async def main():
        async with MockPlc(word_order="CDAB") as plc:
            cfg_path = tmp_path / "cell.toml"
            cfg_path.write_text(cell_toml(paths, plc_port=plc.port, word_order="CDAB", diagnostics_dir=str(diag)))
            cfg = config.load(cfg_path, check_camera=False)
            source = UnpluggableSource(open_source("mock", camera=c.camera, scene=c.scene))
            daemon = app.build(cfg, source=source)
            stop = asyncio.Event()
            task = asyncio.create_task(daemon.run(stop))
            try:
                await plc.wait_ready(20)
                for i in range(len(c.commanded)):
                    source.set_pose(c.W_from_P(i))
                    rid = plc.request(c.commanded[i].opk())
                    a = await plc.wait_answer(rid, timeout_s=60)
                    r = a.result
                    assert r.valid and not r.fault and r.error_code == 0, daemon.last
                    measured = Pose.from_opk(*r.pose)
                    mm, deg = differ(measured, c.W_from_P(i) @ M_from_P.inverse())
                    assert mm < FLOOR_TOL_MM and deg < FLOOR_TOL_DEG
                    mm, deg = differ(measured, c.actual[i])
                    assert mm < TRUTH_TOL_MM and deg < TRUTH_TOL_DEG
                    # the correction brings the measured pose to the commanded one
                    np.testing.assert_allclose(np.array(r.correction[:3]), c.commanded[i].t - measured.t, atol=2e-3)
                    assert r.points >= 6 and 0 < r.rms_px < 0.5 and all(0 < s < 0.1 for s in r.sigma)

                # status page and `photopose status`, while it runs. An answer's latency is
                # recorded once its writes are confirmed, which the PLC may see before.
                await until(lambda: len(daemon.latency_ms) == 3)
                base = f"http://127.0.0.1:{daemon.status_port}"
                status, ctype, body = await asyncio.to_thread(get, base + "/status.json")
                snap = json.loads(body)
                assert snap["status"] == ["ready", "result_valid"] and snap["latency_ms"]["n"] == 3
                status, ctype, body = await asyncio.to_thread(get, base + "/frame.png")
                assert ctype == "image/png" and body[:8] == b"\x89PNG\r\n\x1a\n"
                status, ctype, body = await asyncio.to_thread(get, base + "/")
                assert b"<svg" in body and b"frame.png" in body
                proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "photopose", "status", "--url", base, "--json",
                                                            stdout=asyncio.subprocess.PIPE)
                out, _ = await proc.communicate()
                assert proc.returncode == 0 and json.loads(out)["ack_id"] == rid

                # a frame with too few targets: refused, NaN values, the frame kept for diagnosis
                eye = c.W_from_P(0).t
                source.set_pose(look_at(eye, eye + np.array([0, 0, 2000.0])))  # away from the field
                rid = plc.request(c.commanded[0].opk())
                r = (await plc.wait_answer(rid, timeout_s=60)).result
                assert r.status == Status.READY | Status.FAULT and r.error_code == ErrorCode.TOO_FEW_TARGETS
                assert all(math.isnan(v) for v in r.pose + r.correction + r.sigma) and r.points == 0 or r.points < 6
                await until(lambda: len(list(diag.glob("*.json"))) == 1, timeout=20)
                saved = json.loads(next(diag.glob("*.json")).read_text())
                assert saved["error"] == 1 and "too few" in saved["reason"] and isinstance(saved["detections"], list)
                assert len(list(diag.glob("*.png"))) == 1

                # reset, then the camera is unplugged and plugged back
                await plc.wait_answer(plc.reset_fault())
                assert plc.result().status == Status.READY and plc.result().error_code == 0
                source.gone = True
                source.set_pose(c.W_from_P(0))
                rid = plc.request(c.commanded[0].opk())
                r = (await plc.wait_answer(rid, timeout_s=30)).result
                assert r.error_code == ErrorCode.CAMERA and r.fault and not r.ready and not r.valid
                source.gone = False
                await plc.wait_ready(10)
                assert plc.result().error_code == ErrorCode.CAMERA, "latched until a reset or a good answer"
                rid = plc.request(c.commanded[0].opk())
                r = (await plc.wait_answer(rid, timeout_s=60)).result
                assert r.valid and r.error_code == 0
            finally:
                stop.set()
                await task
            return plc.report()

    report = arun(main(), timeout=300)
    assert report["missed"] == report["duplicated"] == report["unexpected"] == []
    assert report["non_atomic"] == [] and report["stale"] == []
    assert report["heartbeat_max_gap_s"] < fakes.HEARTBEAT_STALL_S


def test_run_command_sigterm_and_bad_config(cell, tmp_path, arun):
    """`photopose run` as a process: files driver, answers, SIGTERM exits 0 with ready cleared;
    a bad config exits 2, lists every problem, and the PLC sees fault + error 5."""
    from photopose.imageio import write_image
    from photopose_mocks.render import render_frame

    c, paths, _ = cell
    frames = tmp_path / "frames"
    frames.mkdir()
    write_image(frames / "f0.png", render_frame(c.camera, c.W_from_P(0), c.scene, seed=9).image)

    async def main():
        async with MockPlc() as plc:
            good = tmp_path / "good.toml"
            good.write_text(cell_toml(paths, plc_port=plc.port, driver="files", frames_glob=str(frames / "*.png"),
                                      status_enabled=False, extra='[logging]\njson = true\n'))
            proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "photopose", "run", "--config", str(good),
                                                        stderr=asyncio.subprocess.PIPE)
            try:
                await plc.wait_ready(30)
                a = await plc.wait_answer(plc.request(c.commanded[0].opk()), timeout_s=30)
                assert a.result.valid
                proc.send_signal(signal.SIGTERM)
                _, err = await asyncio.wait_for(proc.communicate(), 20)
            finally:
                if proc.returncode is None:
                    proc.kill()
                    await proc.wait()
            assert proc.returncode == 0, err.decode()
            assert not plc.result().ready
            events = [json.loads(line).get("event") for line in err.decode().splitlines() if line.startswith("{")]
            assert "answer" in events and events[-1] == "stopped"

            bad = tmp_path / "bad.toml"
            bad.write_text(good.read_text().replace('[daemon]', '[daemon]\nmode = "fast"').replace("timeout_ms = 5000", "timeout_ms = -1")
                           + "[quality]\nmax_rms = 1\n")
            proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "photopose", "run", "--config", str(bad),
                                                        stderr=asyncio.subprocess.PIPE)
            _, err = await asyncio.wait_for(proc.communicate(), 30)
            assert proc.returncode == 2
            msg = err.decode()
            assert "3 configuration error(s)" in msg and "daemon.mode = 'fast'" in msg and "camera.timeout_ms = -1" in msg
            assert "quality.max_rms" in msg
            r = plc.result()
            assert r.fault and not r.ready and r.error_code == ErrorCode.CONFIGURATION

    arun(main(), timeout=120)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_cell_from_the_config_alone_in_server_mode(cell, tmp_path, arun):
    """`[camera] driver = "mock"` and `[plc] mode = "server"`, built from the TOML alone: the
    mock camera renders the field file from the commanded pose, the hand-eye file and the
    configured robot error; the mock PLC, a client, polls the daemon's server. Answers are the
    commanded pose moved by the robot error, within the resection's accuracy; too few targets,
    a reset and the PLC disconnecting and coming back lead to the documented codes."""
    from photopose_mocks.plc import MockPlcClient

    c, paths, _ = cell
    M_from_P = read_pose_json(paths["handeye"])
    offset = [0.3, -0.2, 0.25, 0.02, -0.03, 0.025]
    port = free_port()
    cfg_path = tmp_path / "cell.toml"
    cfg_path.write_text(cell_toml(paths, plc_port=port, plc_mode="server", word_order="DCBA", status_enabled=False,
                                  camera_settings=f"robot_offset = {offset}\nseed = 4\n"))
    cfg = config.load(cfg_path)
    assert cfg.plc["mode"] == "server" and cfg.camera["settings"]["robot_offset"] == offset
    robot_error = Pose.from_opk(*offset)

    async def main():
        daemon = app.build(cfg)
        stop = asyncio.Event()
        task = asyncio.create_task(daemon.run(stop))
        plc = MockPlcClient("127.0.0.1", port, word_order="DCBA")
        try:
            await until(lambda: daemon.plc_up, timeout=20)
            await plc.start()
            await plc.wait_ready(20)
            for i in range(2):
                r = (await plc.wait_answer(plc.request(c.commanded[i].opk()), timeout_s=60)).result
                assert r.valid and r.error_code == 0, daemon.last
                measured = Pose.from_opk(*r.pose)
                mm, deg = differ(measured, c.commanded[i] @ robot_error)
                assert mm < FLOOR_TOL_MM and deg < FLOOR_TOL_DEG
                np.testing.assert_allclose(np.array(r.correction[:3]), c.commanded[i].t - measured.t, atol=2e-3)
                assert r.out_of_tolerance == (np.linalg.norm(r.correction[:3]) > 0.5 or np.max(np.abs(r.correction[3:])) > 0.05)

            # commanded so that the camera looks away from the field: refused with error 1
            eye = c.W_from_P(0).t
            away = look_at(eye, eye + np.array([0, 0, 2000.0])) @ M_from_P.inverse() @ robot_error.inverse()
            r = (await plc.wait_answer(plc.request(away.opk()), timeout_s=60)).result
            assert r.status == Status.READY | Status.FAULT and r.error_code == ErrorCode.TOO_FEW_TARGETS
            assert all(math.isnan(v) for v in r.pose)
            r = (await plc.wait_answer(plc.reset_fault(), timeout_s=10)).result
            assert r.status == Status.READY and r.error_code == 0

            # the PLC disconnects; the request it sends on reconnecting is answered once
            await plc.stop()
            await until(lambda: daemon.plc.clients == 0, timeout=10)
            rid = plc.request(c.commanded[2].opk())
            await plc.start()
            r = (await plc.wait_answer(rid, timeout_s=60)).result
            assert r.valid and differ(Pose.from_opk(*r.pose), c.commanded[2] @ robot_error)[0] < FLOOR_TOL_MM
        finally:
            await plc.stop()
            stop.set()
            await task
        return plc.report()

    report = arun(main(), timeout=300)
    assert report["answered"] == 5 and report["missed"] == report["duplicated"] == report["unexpected"] == [], report
    assert report["non_atomic"] == [] and report["stale"] == [], report
    assert report["heartbeat_max_gap_s"] < fakes.HEARTBEAT_STALL_S, report

"""A simulated robot cell for the demo, the daemon's end-to-end tests and its benchmarks.

The robot is commanded to end-effector poses W_from_M (waypoints) and reaches them with a
small error, as a real robot does; the camera on the end effector then sits at
W_from_P = W_from_M ∘ M_from_P with the true hand-eye transform. The hand-eye transform the
daemon uses is calibrated like on a real cell: rendered frames at calibration stations and
the control points CP1–CP3 measured by the simulated tracker (15 µm + 6 µm/m), through
`photopose handeye`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from photopose import Pose
from photopose_mocks import scenes


@dataclass
class SimCell:
    stations: scenes.HandEyeStations  # scene, camera, true M_from_P, control points, stations
    commanded: list  # W_from_M the PLC commands, per waypoint
    actual: list  # W_from_M the robot reaches (the truth)
    robot_error_mm: float = 0.3  # how far it misses, 1 σ per axis
    robot_error_deg: float = 0.03

    @property
    def scene(self):
        return self.stations.scene

    @property
    def camera(self) -> dict:
        return self.stations.camera

    def W_from_P(self, i: int) -> Pose:
        """Where the camera really is at waypoint i: W_from_P = W_from_M ∘ M_from_P."""
        return self.actual[i] @ self.stations.M_from_P


def sim_cell(seed: int = 0, n_waypoints: int = 10, *, n_stations: int = 1, robot_error_mm: float = 0.3,
             robot_error_deg: float = 0.03) -> SimCell:
    """Waypoints with the camera 0.9–1.3 m from the field, looking at it from up to 25° off its
    normal; the robot misses each by about robot_error_mm and robot_error_deg (1-σ per axis)."""
    rng = np.random.default_rng(seed)
    st = scenes.handeye_stations(seed, n_stations=n_stations)
    P_from_M = st.M_from_P.inverse()
    commanded, actual = [], []
    for _ in range(n_waypoints):
        W_from_M = scenes.random_view(rng, st.scene, distance_mm=(900.0, 1300.0), max_off_normal_deg=25.0, aim_jitter_mm=60.0) @ P_from_M
        miss = Pose.from_opk(*rng.normal(0, robot_error_mm, 3), *rng.normal(0, robot_error_deg, 3))
        commanded.append(W_from_M)
        actual.append(W_from_M @ miss)
    return SimCell(st, commanded, actual, robot_error_mm, robot_error_deg)


def write_calibration(cell: SimCell, directory: str, seed: int = 0) -> dict:
    """camera.json, field.csv (the field in W) and handeye.json, calibrated by `photopose
    handeye` from rendered frames at the cell's stations and the tracker's CP1–CP3. Returns
    the paths."""
    import contextlib
    import io

    from photopose import cli
    from photopose.imageio import write_image
    from photopose.io import write_json
    from photopose_mocks.render import render_frame

    os.makedirs(directory, exist_ok=True)
    paths = {k: os.path.join(directory, f) for k, f in (("camera", "camera.json"), ("field", "field.csv"), ("handeye", "handeye.json"))}
    write_json(paths["camera"], cell.camera)
    cell.scene.write_field(paths["field"])
    rng = np.random.default_rng(seed + 1)
    argv = ["handeye", "--camera", paths["camera"], "--field", paths["field"], "--out", paths["handeye"], "--json"]
    for i, W_from_P in enumerate(cell.stations.W_from_P):
        image_path = os.path.join(directory, f"station{i}.png")
        write_image(image_path, render_frame(cell.camera, W_from_P, cell.scene, seed=seed + 100 + i).image)
        cp_path = os.path.join(directory, f"station{i}_cp.csv")
        scenes.write_points(cp_path, cell.stations.measured_control(i, rng))
        argv += ["--image", image_path, "--control-points", cp_path]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = cli.main(argv)
    if status != 0:
        raise RuntimeError(f"photopose handeye failed ({status}): {out.getvalue()}")
    return paths


def cell_toml(paths: dict, *, plc_port: int, word_order: str = "ABCD", driver: str = "mock", frames_glob: str | None = None, status_port: int = 0,
              status_enabled: bool = True, diagnostics_dir: str | None = None, extra: str = "", plc_mode: str = "client",
              camera_settings: str = "") -> str:
    """The daemon's config for the simulated cell (absolute paths: it may be written anywhere).
    `camera_settings`: more lines of the [camera] section (e.g. the mock camera's robot error)."""
    paths = {k: os.path.abspath(v) for k, v in paths.items() if k in ("camera", "field", "handeye")}
    frames_glob = frames_glob and os.path.abspath(frames_glob)
    diagnostics_dir = diagnostics_dir and os.path.abspath(diagnostics_dir)
    camera = f'driver = "{driver}"\n' + (f'path = "{frames_glob}"\n' if frames_glob else "") + camera_settings
    link = 'mode = "server"\nbind = "127.0.0.1"' if plc_mode == "server" else 'host = "127.0.0.1"'
    diag = f'[diagnostics]\ndir = "{diagnostics_dir}"\nmax_mb = 50\n' if diagnostics_dir else ""
    return f"""[camera]
{camera}timeout_ms = 5000
[calibration]
camera = "{paths['camera']}"
field = "{paths['field']}"
handeye = "{paths['handeye']}"
[plc]
{link}
port = {plc_port}
word_order = "{word_order}"
poll_ms = 5
[daemon]
measure_timeout_ms = 10000
[status]
enabled = {str(status_enabled).lower()}
port = {status_port}
{diag}{extra}"""

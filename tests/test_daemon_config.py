"""The daemon's config file and register map: every config problem listed at once, the
register codec in every word order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from photopose.daemon import config
from photopose.daemon.config import ConfigError
from photopose.daemon.registers import RESULT_LEN, VALUES_LEN, ErrorCode, Header, RegisterMap, Status, Values


def write_cell(tmp_path, extra: str = "", **sections) -> str:
    for name in ("camera.json", "field.csv", "handeye.json", "f0.png"):
        (tmp_path / name).write_text("x")
    text = """
[camera]
driver = "files"
path = "f*.png"
[calibration]
camera = "camera.json"
field = "field.csv"
handeye = "handeye.json"
[plc]
port = 1502
""" + extra
    p = tmp_path / "cell.toml"
    p.write_text(text)
    return str(p)


def test_valid_config_with_defaults_and_paths_relative_to_the_file(tmp_path):
    path = write_cell(tmp_path)
    cfg = config.parse(open(path).read(), path)
    assert cfg.plc == {"mode": "client", "host": "127.0.0.1", "bind": "127.0.0.1", "port": 1502, "unit": 1, "word_order": "ABCD", "command_base": 0,
                       "result_base": 100, "poll_ms": 20, "timeout_ms": 500}
    assert cfg.calibration["camera"] == str(tmp_path / "camera.json")
    assert cfg.calibration["bits"] == 14 and cfg.daemon["mode"] == "request"
    assert cfg.status["host"] == "127.0.0.1"


def test_every_error_listed_at_once(tmp_path):
    path = write_cell(tmp_path, """
[plc2]
x = 1
[quality]
max_rms_px = -1
colour = "red"
[daemon]
mode = "sometimes"
[status]
port = "80"
[logging]
file = "no/such/dir/log.txt"
[diagnostics]
dir = "no/such/failed"
""")
    text = open(path).read().replace('port = 1502', 'port = 70000\nword_order = "ABDC"\nresult_base = 5').replace('driver = "files"', 'driver = "usb"')
    text = text.replace('handeye = "handeye.json"', 'handeye = "missing.json"')
    with pytest.raises(ConfigError) as e:
        config.parse(text, path)
    keys = {k for k, _, _ in e.value.errors}
    assert keys == {"plc2", "quality.max_rms_px", "quality.colour", "daemon.mode", "status.port", "plc.port",
                    "plc.word_order", "plc.result_base", "camera.driver", "calibration.handeye", "logging.file",
                    "diagnostics.dir"}
    msg = str(e.value)
    assert msg.startswith(path) and "plc.port = 70000: must be in 1..65535" in msg and "12 configuration error(s)" in msg
    assert "overlaps command block 0..13" in msg and "unknown key" in msg


def test_required_keys_and_driver_specific_keys(tmp_path):
    with pytest.raises(ConfigError) as e:
        config.parse('[camera]\ndriver = "aravis"\n', str(tmp_path / "c.toml"))
    keys = {k for k, _, _ in e.value.errors}
    assert keys == {"camera.driver", "calibration.camera", "calibration.field", "calibration.handeye"}
    assert "setting 'address' is required" in str(e.value), "the driver checks its own settings"
    with pytest.raises(ConfigError) as e:
        config.parse('[camera]\ndriver = "aravis"\naddress = "127.0.0.5"\nexposure = 5\n', str(tmp_path / "c.toml"))
    assert "unknown setting(s) exposure" in str(e.value)
    with pytest.raises(ConfigError) as e:
        config.parse('[camera]\ndriver = "files"\npath = "nothing*.png"\n[calibration]\ncamera=1\nfield="f"\nhandeye="h"\nbits=13', str(tmp_path / "c.toml"))
    errors = {k: why for k, _, why in e.value.errors}
    assert errors["camera.path"] == "matches no file" and errors["calibration.camera"] == "must be a string"
    assert errors["calibration.bits"] == "must be even, 8..20"


def test_bad_toml_and_missing_file(tmp_path):
    from photopose.errors import InputError

    with pytest.raises(InputError, match="invalid TOML"):
        config.parse("[camera\n", "x.toml")
    with pytest.raises(InputError, match="file not found"):
        config.load(tmp_path / "none.toml")


@pytest.mark.parametrize("order,regs", [("ABCD", [0x42F6, 0xE979]), ("CDAB", [0xE979, 0x42F6]),
                                        ("BADC", [0xF642, 0x79E9]), ("DCBA", [0x79E9, 0xF642])])
def test_register_codec_word_orders(order, regs):
    m = RegisterMap(0, 100, order)
    req = m.encode_request(1, 42, [123.456, 0, 0, 0, 0, 0])
    assert req[:4] == [1, 42] + regs
    decoded = m.decode_request(req)
    assert decoded.command == 1 and decoded.request_id == 42
    assert decoded.commanded[0] == pytest.approx(123.456, rel=1e-7)
    v = Values(np.array([123.456, 2, 3, 4, 5, 6.0]), np.arange(6.0), 0.25, 77, np.array([0.01, 0.02, 0.03]))
    enc = m.encode_values(v)
    assert len(enc) == VALUES_LEN == RESULT_LEN - 4 and enc[:2] == regs and enc[26] == 77
    back = m.decode_values(enc)
    np.testing.assert_allclose(back.pose, v.pose, rtol=1e-7)
    np.testing.assert_allclose(back.sigma_xyz_mm, v.sigma_xyz_mm, rtol=1e-6)
    nan = m.decode_values(m.encode_values(Values()))
    assert all(math.isnan(x) for x in list(nan.pose) + list(nan.correction) + [nan.rms_px]) and nan.n_points == 0
    h = Header(Status.READY | Status.FAULT, 0x1FFFF, ErrorCode.QUALITY_GATE, 7)
    assert m.encode_header(h) == [9, 0xFFFF, 2, 7]


def test_register_map_rejects_overlap_and_bad_order():
    with pytest.raises(ValueError, match="overlaps"):
        RegisterMap(0, 10)
    with pytest.raises(ValueError, match="word order"):
        RegisterMap(0, 100, "ABDC")
    RegisterMap(37, 0)  # adjacent blocks are fine


def test_example_config_matches_the_schema():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "packaging" / "cell.example.toml"
    with pytest.raises(ConfigError) as e:
        config.parse(path.read_text(), str(path))
    # only what cannot exist on a development machine: the cell's own files
    expected = {"calibration.camera", "calibration.field", "calibration.handeye"}
    if not Path("/var/lib/photopose").is_dir():
        expected.add("diagnostics.dir")
    assert {k for k, _, _ in e.value.errors} == expected


def test_tracker_section_optional_and_checked(tmp_path):
    path = write_cell(tmp_path)
    assert config.parse(open(path).read(), path).tracker["enabled"] is False
    cfg = config.parse(open(path).read() + '[tracker]\nkind = "ascii"\nhost = "127.0.0.1"\nport = 5000\nrequired = true\n', path)
    assert cfg.tracker["enabled"] and cfg.tracker["settings"] == {"host": "127.0.0.1", "port": 5000} and cfg.tracker["point"] == "CP1"
    with pytest.raises(ConfigError) as e:
        config.parse(open(path).read() + '[tracker]\nport = 5000\n', path)
    assert [k for k, _, _ in e.value.errors] == ["tracker.kind"]
    with pytest.raises(ConfigError, match="bad tracker settings"):
        config.parse(open(path).read() + '[tracker]\nkind = "ascii"\nport = 5000\n', path)


def test_plc_server_mode_keys(tmp_path):
    path = write_cell(tmp_path)
    text = open(path).read()
    cfg = config.parse(text.replace("[plc]\n", '[plc]\nmode = "server"\nbind = "0.0.0.0"\n'), path)
    assert cfg.plc["mode"] == "server" and cfg.plc["bind"] == "0.0.0.0" and cfg.plc["port"] == 1502
    assert config.parse(text.replace("[plc]\n", '[plc]\nmode = "server"\n'), path).plc["bind"] == "127.0.0.1"
    with pytest.raises(ConfigError) as e:  # keys of the other mode are errors, not ignored
        config.parse(text.replace("[plc]\n", '[plc]\nmode = "server"\nhost = "10.0.0.1"\nunit = 3\n'), path)
    assert {k for k, _, _ in e.value.errors} == {"plc.host", "plc.unit"} and "the PLC connects to the daemon" in str(e.value)
    with pytest.raises(ConfigError) as e:
        config.parse(text.replace("[plc]\n", '[plc]\nbind = "127.0.0.1"\n'), path)
    assert [k for k, _, _ in e.value.errors] == ["plc.bind"] and "only for mode 'server'" in str(e.value)
    with pytest.raises(ConfigError, match="plc.mode = 'slave'"):
        config.parse(text.replace("[plc]\n", '[plc]\nmode = "slave"\n'), path)


def test_mock_camera_settings_checked(tmp_path):
    path = write_cell(tmp_path)
    text = open(path).read().replace('driver = "files"\npath = "f*.png"', 'driver = "mock"')
    cfg = config.parse(text.replace('driver = "mock"', 'driver = "mock"\nrobot_offset = [0.5, 0, 0, 0, 0, 0.1]\nrobot_noise_mm = 0.05'), path)
    assert cfg.camera["settings"] == {"robot_offset": [0.5, 0, 0, 0, 0, 0.1], "robot_noise_mm": 0.05}
    for bad, why in (('robot_offset = [1, 2]', "must be 6 numbers"), ('robot_offset = [1, 2, 3, 4, 5, "6"]', "'robot_offset[5]' must be float"),
                     ("robot_noise_deg = -1", "must be a number >= 0"), ("coded_radius_mm = 0", "must be a positive number"),
                     ("colour = 1", "unknown setting(s) colour")):
        with pytest.raises(ConfigError) as e:
            config.parse(text.replace('driver = "mock"', f'driver = "mock"\n{bad}'), path)
        assert [k for k, _, _ in e.value.errors] == ["camera.driver"] and why in str(e.value), (bad, str(e.value))

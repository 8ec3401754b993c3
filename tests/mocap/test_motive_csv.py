"""Motive CSV reader on the three real exports in /work/shared/data/motive/ and on small
files written here from a known Z-up truth.

Counts on the real files are taken independently with the csv module over raw rows, and
first/last poses are copied from the files and converted by hand:
Y-up -> Z-up is (x, y, z) -> (x, -z, y); a quaternion X, Y, Z, W becomes [W, X, -Z, Y].
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from swarm.errors import ConfigError
from swarm.mocap import axes
from swarm.mocap.motive_csv import MotiveCsvSource, read_motive_csv
from swarm.core.rotations import quat_to_matrix, random_quats

from conftest import SHARED  # noqa: E402  (tests/conftest.py: finds shared/ wherever CI lays it)

DATA = SHARED / "data" / "motive"
F121 = DATA / "hmv-s16_motive_1.21_quaternion.csv"
F122 = DATA / "rigid-body-motion_motive_1.22_euler.csv"
F123 = DATA / "pathviewr_motive_1.23_3bodies.csv"

needs_data = pytest.mark.skipif(not F123.exists(), reason="real Motive exports not present")

M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def raw_counts(path: Path) -> tuple[int, list[str], dict[str, int]]:
    """(data rows, rigid body names, rows in which a body has an empty cell), from raw csv rows."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    frame_row = next(i for i, r in enumerate(rows) if r and r[0] == "Frame")
    header = [r for r in rows[1:frame_row] if any(c.strip() for c in r)]
    types, names = header[0], header[1]
    bodies: list[str] = []
    cols: dict[str, list[int]] = {}
    for c, (t, n) in enumerate(zip(types, names)):
        if t == "Rigid Body":
            if n not in cols:
                bodies.append(n)
                cols[n] = []
            cols[n].append(c)
    data = [r for r in rows[frame_row + 1 :] if any(c.strip() for c in r)]
    lost = {b: sum(1 for r in data if any(r[c].strip() == "" for c in cols[b])) for b in bodies}
    return len(data), bodies, lost


def xyzw_to_world(x, y, z, w):
    """By hand: conjugation by +90 deg about x maps the vector part (x, y, z) -> (x, -z, y)."""
    return np.array([w, x, -z, y])


def same_rotation(q1, q2, atol=1e-9):
    return bool(np.allclose(q1, q2, atol=atol) or np.allclose(q1, -q2, atol=atol))


# ---------------------------------------------------------------- real files


@needs_data
@pytest.mark.parametrize(
    "path, units, n_frames, bodies, lost",
    [
        (F121, None, 250, ["Rigid Body 1"], {"Rigid Body 1": 0}),
        (F122, "mm", 227, ["RigidBody 01", "RigidBody 02"], {"RigidBody 01": 0, "RigidBody 02": 0}),
        (F123, None, 934, ["device02", "device03", "device05"], {"device02": 1, "device03": 2, "device05": 186}),
    ],
)
def test_real_files_counts(path, units, n_frames, bodies, lost):
    raw_n, raw_bodies, raw_lost = raw_counts(path)
    assert (raw_n, raw_bodies, raw_lost) == (n_frames, bodies, lost)  # what the file holds
    take = read_motive_csv(path, units=units)
    assert take.n_frames == n_frames
    assert list(take.body_names) == bodies
    assert take.lost_counts() == lost
    for name in bodies:
        v = take.valid[name]
        assert np.isnan(take.positions[name][~v]).all() and np.isnan(take.quaternions[name][~v]).all()
        assert np.isfinite(take.positions[name][v]).all() and np.isfinite(take.quaternions[name][v]).all()


@needs_data
def test_real_1_23_metadata_frames_and_gaps():
    take = read_motive_csv(F123)
    assert take.format_version == "1.23"
    assert take.rotation_type == "quaternion" and take.euler_order is None
    assert take.length_units == "m" and take.frame_rate == 100.0
    assert take.frame_numbers[0] == 72210 and take.frame_numbers[-1] == 105100
    jumps = np.flatnonzero(np.diff(take.frame_numbers) != 1)
    assert [(int(take.frame_numbers[j]), int(take.frame_numbers[j + 1])) for j in jumps] == [
        (72838, 76400),
        (76552, 87499),
        (87551, 97401),
        (97449, 105051),
    ]
    assert take.times[0] == pytest.approx(722.1) and take.times[-1] == pytest.approx(1051.0)
    # frame 72294: device02 lost (all eight cells empty), device03 tracked
    k = int(np.flatnonzero(take.frame_numbers == 72294)[0])
    assert not take.valid["device02"][k] and take.valid["device03"][k]
    assert take.marker_error["device03"][k] == pytest.approx(0.000224)


@needs_data
def test_real_1_23_first_and_last_pose_by_hand():
    take = read_motive_csv(F123)
    # frame 72210: device02 rot X,Y,Z,W = 0.134648,-0.97705,-0.111668,0.121543; pos 0.142319,0.160392,2.000101
    assert np.allclose(take.positions["device02"][0], [0.142319, -2.000101, 0.160392])
    assert np.allclose(take.quaternions["device02"][0], xyzw_to_world(0.134648, -0.97705, -0.111668, 0.121543))
    # frame 105100: device02 0.099654,-0.981775,-0.052489,-0.153074; 0.057168,0.310471,0.346319
    assert np.allclose(take.positions["device02"][-1], [0.057168, -0.346319, 0.310471])
    assert np.allclose(take.quaternions["device02"][-1], xyzw_to_world(0.099654, -0.981775, -0.052489, -0.153074))
    # frame 105100: device05 0.120744,-0.973734,0.030801,0.190565; 0.082716,0.25611,0.430917
    assert np.allclose(take.positions["device05"][-1], [0.082716, -0.430917, 0.25611])
    assert np.allclose(take.quaternions["device05"][-1], xyzw_to_world(0.120744, -0.973734, 0.030801, 0.190565))


@needs_data
def test_real_1_21_first_and_last_pose_by_hand():
    take = read_motive_csv(F121)
    assert take.format_version == "1.21" and take.frame_rate == 120.0 and take.length_units == "m"
    assert take.times[1] == pytest.approx(0.008333)  # `Time` header, not `Time (Seconds)`
    # frame 0: 0.000035,0.000016,-0.000030,-1.000000 ; 0.060002,0.019150,0.076611 ; Error Per Marker 0.000004
    assert np.allclose(take.positions["Rigid Body 1"][0], [0.060002, -0.076611, 0.019150])
    assert np.allclose(take.quaternions["Rigid Body 1"][0], xyzw_to_world(0.000035, 0.000016, -0.000030, -1.0))
    assert take.marker_error["Rigid Body 1"][0] == pytest.approx(0.000004)
    # frame 249: -0.000041,-0.000154,0.000022,-1.000000 ; 0.060349,0.019146,0.076408
    assert np.allclose(take.positions["Rigid Body 1"][-1], [0.060349, -0.076408, 0.019146])
    assert np.allclose(take.quaternions["Rigid Body 1"][-1], xyzw_to_world(-0.000041, -0.000154, 0.000022, -1.0))


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _euler_world_matrix(x_deg, y_deg, z_deg):
    """By hand: R = Rx Ry Rz in Motive's Y-up axes, then R_w = M R M^T."""
    r = _rx(np.radians(x_deg)) @ _ry(np.radians(y_deg)) @ _rz(np.radians(z_deg))
    return M @ r @ M.T


@needs_data
def test_real_1_22_euler_millimetres_first_and_last_pose_by_hand():
    take = read_motive_csv(F122, units="mm")
    assert take.format_version == "1.22" and take.rotation_type == "euler" and take.euler_order == "XYZ"
    assert take.frame_rate == 60.0
    # frame 0, RigidBody 01: rot -5.911591,29.923708,2.317891 deg; pos -10.650912,155.687256,-27.749178 mm
    assert np.allclose(take.positions["RigidBody 01"][0], [-0.010650912, 0.027749178, 0.155687256])
    assert np.allclose(quat_to_matrix(take.quaternions["RigidBody 01"][0]),
                       _euler_world_matrix(-5.911591, 29.923708, 2.317891))
    # frame 226, RigidBody 01: -5.268614,30.829668,2.246521 ; -10.656032,155.813583,-27.190845
    assert np.allclose(take.positions["RigidBody 01"][-1], [-0.010656032, 0.027190845, 0.155813583])
    assert np.allclose(quat_to_matrix(take.quaternions["RigidBody 01"][-1]),
                       _euler_world_matrix(-5.268614, 30.829668, 2.246521))
    # frame 0, RigidBody 02: -0.059946,0.921748,0.35524 ; 1.707759,155.829163,174.712875
    assert np.allclose(take.positions["RigidBody 02"][0], [0.001707759, -0.174712875, 0.155829163])
    assert np.allclose(quat_to_matrix(take.quaternions["RigidBody 02"][0]),
                       _euler_world_matrix(-0.059946, 0.921748, 0.35524))
    # a declared other order changes the result
    zyx = read_motive_csv(F122, units="mm", euler_order="ZYX")
    assert zyx.euler_order == "ZYX"
    assert not same_rotation(zyx.quaternions["RigidBody 01"][0], take.quaternions["RigidBody 01"][0], atol=1e-4)


@needs_data
def test_real_source_keys_by_agent_and_marks_lost():
    src = MotiveCsvSource(F123, bodies={1: "device02", 5: "device05"})
    frames = list(src)
    assert len(frames) == 934 and set(frames[0].bodies) == {"device02", "device05"}  # keyed by name
    assert src.bodies == {1: "device02", 5: "device05"}
    assert frames[0].frame_number == 72210 and frames[0].t == pytest.approx(722.1)
    assert all(b.t >= a.t for a, b in zip(frames, frames[1:]))
    lost = [f for f in frames if not f.bodies["device02"].valid]
    assert [f.frame_number for f in lost] == [72294]
    pose = lost[0].bodies["device02"]
    assert np.isnan(pose.position).all() and np.isnan(pose.quaternion).all()
    assert sum(not f.bodies["device05"].valid for f in frames) == 186
    # frame 72210 device05 pos 0.17308,0.242512,2.660563 (Y-up) -> (x, -z, y)
    assert np.allclose(frames[0].bodies["device05"].position, [0.17308, -2.660563, 0.242512])
    assert MotiveCsvSource(F123).bodies == {n: n for n in ("device02", "device03", "device05")}
    src.close()
    assert list(src) == []


@needs_data
def test_real_missing_body_lists_the_bodies():
    with pytest.raises(ConfigError) as err:
        MotiveCsvSource(F123, bodies={"cf1": "device09"})
    msg = str(err.value)
    assert "\n" not in msg and str(F123) in msg and "device09" in msg
    assert "device02, device03, device05" in msg
    assert err.value.exit_code == 2


@needs_data
def test_real_euler_file_without_length_units_needs_units():
    with pytest.raises(ConfigError, match="Length Units"):
        read_motive_csv(F122)


# ---------------------------------------------------------------- files written from a known truth


def _fmt(v: float) -> str:
    return "" if np.isnan(v) else f"{v:.9f}"


def write_take(
    path: Path,
    bodies: dict[str, tuple[np.ndarray, np.ndarray]],
    frames: np.ndarray,
    times: np.ndarray,
    meta: str = ("Format Version,1.23,Take Name,t,Export Frame Rate,120.000000,Rotation Type,Quaternion,"
                 "Length Units,Millimeters,Coordinate Space,Global"),
    euler: bool = False,
    time_label: str = "Time (Seconds)",
    error_label: str = "Mean Marker Error",
) -> None:
    """A Motive-1.23-like export: each body (pos (n,3), rot (n,4) X,Y,Z,W or (n,3) Euler deg)
    followed by a marker block, quoted hex IDs, a blank line of commas in the data."""
    types, names, ids, kinds, labels = [",Type"], [",Name"], [",ID"], [","], [f"Frame,{time_label}"]
    n = len(frames)
    cells: list[list[str]] = [[] for _ in range(n)]
    for b, (name, (pos, rot)) in enumerate(bodies.items()):
        rot_axes = "XYZ" if euler else "XYZW"
        width = len(rot_axes) + 4
        hexid = f'"{0x9E207518D8A311E9 + b:X}"'
        types.append(",".join(["Rigid Body"] * width))
        names.append(",".join([name] * width))
        ids.append(",".join([hexid] * width))
        kinds.append(",".join(["Rotation"] * len(rot_axes) + ["Position"] * 3 + [error_label]))
        labels.append(",".join(list(rot_axes) + ["X", "Y", "Z", ""]))
        types.append("Marker,Marker,Marker")
        names.append(",".join([f"{name}:Marker1"] * 3))
        ids.append("FB9B0,FB9B0,FB9B0")
        kinds.append("Position,Position,Position")
        labels.append("X,Y,Z")
        for k in range(n):
            lost = np.isnan(pos[k]).any()
            cells[k] += [_fmt(v) for v in rot[k]] + [_fmt(v) for v in pos[k]] + ["" if lost else "0.000100"]
            cells[k] += ["", "", ""] if lost else ["1.0", "2.0", "3.0"]  # a marker: ignored
    lines = [meta, "", ",".join(types), ",".join(names), ",".join(ids), ",".join(kinds), ",".join(labels)]
    ncols = len(lines[-1].split(","))
    for k in range(n):
        lines.append(",".join([str(frames[k]), f"{times[k]:.6f}"] + cells[k]))
        if k == 1:
            lines.append("," * (ncols - 1))  # a blank line of commas
    path.write_text("\n".join(lines) + "\n")


def test_round_trip_from_known_z_up_truth(tmp_path):
    rng = np.random.default_rng(3)
    n = 6
    truth_p = {"cf1": rng.uniform(-2, 2, (n, 3)), "cf2": rng.uniform(-2, 2, (n, 3))}
    truth_q = {"cf1": random_quats(rng, n), "cf2": random_quats(rng, n)}
    truth_p["cf2"][3] = np.nan  # cf2 lost in frame index 3
    bodies = {}
    for name in truth_p:
        pos_mm = axes.position_from_world(truth_p[name], "y", "mm")
        q_yup = axes.quat_from_world(truth_q[name], "y")
        bodies[name] = (pos_mm, q_yup[:, [1, 2, 3, 0]])  # X, Y, Z, W columns
    frames = np.array([72210, 72211, 72212, 72300, 72301, 72302])
    times = frames / 120.0
    path = tmp_path / "take.csv"
    write_take(path, bodies, frames, times)

    take = read_motive_csv(path)
    assert take.body_names == ("cf1", "cf2") and take.length_units == "mm" and take.n_frames == n
    assert np.array_equal(take.frame_numbers, frames)
    assert take.lost_counts() == {"cf1": 0, "cf2": 1}
    assert np.allclose(take.positions["cf1"], truth_p["cf1"], atol=1e-9)
    for k in range(n):
        assert same_rotation(take.quaternions["cf1"][k], truth_q["cf1"][k], atol=1e-8)
    assert not take.valid["cf2"][3] and np.isnan(take.positions["cf2"][3]).all()
    ok = take.valid["cf2"]
    assert np.allclose(take.positions["cf2"][ok], truth_p["cf2"][ok], atol=1e-9)
    assert take.marker_error["cf1"][0] == pytest.approx(1e-7)  # 0.0001 mm

    # a Z-up file in metres with the config overriding the header's units
    over = read_motive_csv(path, units="m", up_axis="z")
    assert np.allclose(over.positions["cf1"], bodies["cf1"][0])


def test_euler_file_with_declared_order_and_old_labels(tmp_path):
    ang = np.array([[10.0, 20.0, 30.0], [-40.0, 5.0, 170.0]])
    pos = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    path = tmp_path / "euler.csv"
    meta = "Format Version,1.21,Take Name,t,Rotation Type,ZYX,Length Units,Meters"
    write_take(path, {"rb": (pos, ang)}, np.array([0, 1]), np.array([0.0, 0.1]), meta=meta, euler=True,
               time_label="Time", error_label="Error Per Marker")
    take = read_motive_csv(path)
    assert take.rotation_type == "euler" and take.euler_order == "ZYX"
    for k in range(2):
        r = _rz(np.radians(ang[k, 2])) @ _ry(np.radians(ang[k, 1])) @ _rx(np.radians(ang[k, 0]))
        assert np.allclose(quat_to_matrix(take.quaternions["rb"][k]), M @ r @ M.T)
    assert np.allclose(take.positions["rb"], [[1.0, -3.0, 2.0], [4.0, -6.0, 5.0]])
    assert take.marker_error["rb"][0] == pytest.approx(0.0001)


# ---------------------------------------------------------------- clear errors


def _one_line_config_error(excinfo, path) -> str:
    msg = str(excinfo.value)
    assert isinstance(excinfo.value, ConfigError) and excinfo.value.exit_code == 2
    assert "\n" not in msg and str(path) in msg
    return msg


def test_error_not_a_motive_export(tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("time,x,y,z\n0,1,2,3\n")
    with pytest.raises(ConfigError) as err:
        read_motive_csv(path)
    assert "not a Motive CSV export" in _one_line_config_error(err, path)


def test_error_empty_and_missing_file(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ConfigError) as err:
        read_motive_csv(empty)
    assert "not a Motive CSV export" in _one_line_config_error(err, empty)
    missing = tmp_path / "nope.csv"
    with pytest.raises(ConfigError) as err:
        read_motive_csv(missing)
    assert "cannot read" in _one_line_config_error(err, missing)


def _small(tmp_path, meta=None, euler=False, **kw) -> Path:
    path = tmp_path / "small.csv"
    rot = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    if euler:
        rot = rot[:, :3]
    args = {} if meta is None else {"meta": meta}
    write_take(path, {"rb1": (np.zeros((2, 3)), rot), "rb2": (np.ones((2, 3)), rot)}, np.array([5, 6]),
               np.array([0.05, 0.06]), euler=euler, **args, **kw)
    return path


def test_error_missing_body_lists_bodies(tmp_path):
    path = _small(tmp_path)
    with pytest.raises(ConfigError) as err:
        MotiveCsvSource(path, bodies={"a": "rb1", "b": "rb7"})
    msg = _one_line_config_error(err, path)
    assert "'rb7'" in msg and "rb1, rb2" in msg


def test_error_unsupported_rotation_type(tmp_path):
    path = _small(tmp_path, meta="Format Version,1.23,Rotation Type,Axis Angle,Length Units,Meters")
    with pytest.raises(ConfigError) as err:
        read_motive_csv(path)
    assert "unsupported Rotation Type 'Axis Angle'" in _one_line_config_error(err, path)


def test_error_rotation_columns_disagree_with_header(tmp_path):
    path = _small(tmp_path, meta="Format Version,1.23,Rotation Type,Quaternion,Length Units,Meters", euler=True)
    with pytest.raises(ConfigError) as err:
        read_motive_csv(path)
    assert "euler rotation columns" in _one_line_config_error(err, path)


def test_error_bad_number_names_row_and_column(tmp_path):
    path = _small(tmp_path)
    text = path.read_text().splitlines()
    # file line 9 is the data row of frame 6 (frame 5 on line 8, then a blank line of commas)
    assert text[8].startswith("6,") and set(text[9]) == {","}
    cells = text[8].split(",")
    cells[4] = "abc"  # rb1 rotation Z
    text[8] = ",".join(cells)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(ConfigError) as err:
        read_motive_csv(path)
    assert "row 9, column 5: 'abc' is not a number" in _one_line_config_error(err, path)


def test_error_bad_config_values(tmp_path):
    path = _small(tmp_path)
    for kwargs, text in [({"units": "inch"}, "units"), ({"up_axis": "x"}, "up axis")]:
        with pytest.raises(ConfigError) as err:
            read_motive_csv(path, **kwargs)
        assert text in _one_line_config_error(err, path)
    eul = _small(tmp_path, meta="Format Version,1.22,Length Units,Meters", euler=True)
    with pytest.raises(ConfigError) as err:
        read_motive_csv(eul, euler_order="XXZ")
    assert "Euler order" in _one_line_config_error(err, eul)
    assert read_motive_csv(eul).euler_order == "XYZ"  # the documented default


def test_error_no_rigid_bodies(tmp_path):
    path = tmp_path / "markers.csv"
    path.write_text(
        "Format Version,1.23,Length Units,Meters\n\n"
        ",Type,Marker,Marker,Marker\n,Name,m1,m1,m1\n,ID,1,1,1\n,,Position,Position,Position\n"
        "Frame,Time (Seconds),X,Y,Z\n0,0.0,1,2,3\n"
    )
    with pytest.raises(ConfigError) as err:
        read_motive_csv(path)
    assert "no rigid bodies" in _one_line_config_error(err, path)


def test_partly_empty_pose_is_lost_as_a_whole(tmp_path):
    path = _small(tmp_path)
    text = path.read_text().splitlines()
    cells = text[7].split(",")  # frame 5
    assert cells[0] == "5"
    cells[7] = ""  # rb1 Position Y only
    text[7] = ",".join(cells)
    path.write_text("\n".join(text) + "\n")
    take = read_motive_csv(path)
    assert take.lost_counts() == {"rb1": 1, "rb2": 0}
    assert np.isnan(take.positions["rb1"][0]).all() and np.isnan(take.quaternions["rb1"][0]).all()
    assert take.length_units == "mm"
    assert np.allclose(take.positions["rb2"][0], [0.001, -0.001, 0.001])  # (1, 1, 1) mm, Y-up


@needs_data
def test_mangled_real_headers_give_config_errors_never_tracebacks():
    """Invariant: whatever is cut, blanked or garbled, the reader returns or raises ConfigError."""
    import random

    from swarm.mocap.motive_csv import parse_motive_rows, read_rows

    base = [read_rows(f)[:30] for f in (F121, F122, F123)]
    rng = random.Random(1)
    junk = ["", "x", "nan", "1e400", "Rigid Body", "Frame", "Time", "W", "Rotation", "Position", "Quaternion"]
    for _ in range(300):
        rows = [list(r) for r in rng.choice(base)]
        for _ in range(rng.randint(1, 3)):
            if not rows:
                break
            r = rng.randrange(len(rows))
            op = rng.randrange(5)
            if op == 0 and rows[r]:
                rows[r][rng.randrange(len(rows[r]))] = rng.choice(junk)
            elif op == 1:
                del rows[r]
            elif op == 2:
                rows[r] = rows[r][: rng.randrange(len(rows[r]) + 1)]
            elif op == 3:
                rows.insert(r, [""] * 5)
            else:
                rows = rows[: r + 1]
        try:
            take = parse_motive_rows(rows, "mangled.csv", units="mm")
        except ConfigError as exc:
            assert "\n" not in str(exc) and str(exc).startswith("mangled.csv")
        else:
            for name in take.body_names:  # what parses is consistent: lost <=> NaN
                v = take.valid[name]
                assert np.isfinite(take.positions[name][v]).all()
                assert np.isnan(take.positions[name][~v]).all()


def test_error_two_rigid_bodies_with_one_name(tmp_path):
    path = tmp_path / "dup.csv"
    rot = np.array([[0.0, 0.0, 0.0, 1.0]])
    write_take(path, {"rb": (np.zeros((1, 3)), rot)}, np.array([0]), np.array([0.0]))
    text = path.read_text().splitlines()
    # append a second block named "rb" after the marker block
    extra = {2: ",Rigid Body" * 8, 3: ",rb" * 8, 4: ',"AB"' * 8,
             5: ",Rotation" * 4 + ",Position" * 3 + ",Mean Marker Error",
             6: ",X,Y,Z,W,X,Y,Z,", 7: ",0,0,0,1,0,0,0,0"}
    for k, add in extra.items():
        text[k] += add
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(ConfigError) as err:
        read_motive_csv(path)
    assert "a second rigid body named 'rb'" in _one_line_config_error(err, path)


def test_euler_order_argument_overrides_the_header(tmp_path):
    ang = np.array([[10.0, 20.0, 30.0]])
    path = tmp_path / "e.csv"
    write_take(path, {"rb": (np.zeros((1, 3)), ang)}, np.array([0]), np.array([0.0]),
               meta="Format Version,1.23,Rotation Type,ZYX,Length Units,Meters", euler=True)
    assert read_motive_csv(path).euler_order == "ZYX"
    take = read_motive_csv(path, euler_order="yxz")
    assert take.euler_order == "YXZ"
    r = _ry(np.radians(20.0)) @ _rx(np.radians(10.0)) @ _rz(np.radians(30.0))
    assert np.allclose(quat_to_matrix(take.quaternions["rb"][0]), M @ r @ M.T)

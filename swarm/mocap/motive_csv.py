"""OptiTrack Motive CSV exports as a pose source (format versions 1.21, 1.22, 1.23).

Layout of an export (see docs/mocap.md): row 1 holds key,value metadata pairs (`Format
Version`, `Rotation Type`, `Length Units`, ...; keys vary by version), then a blank row, then
header rows Type / Name / [ID] / kind (Rotation, Position, Mean Marker Error, Error Per
Marker, Marker Quality) / axis (`Frame`, `Time` or `Time (Seconds)`, X, Y, Z[, W]), then one
row per frame. Columns are located from those header rows, never by fixed index. Only
`Rigid Body` columns are read; markers are ignored. An empty cell is a lost pose.

:func:`parse_motive_rows` is pure (rows in, :class:`MotiveTake` out); :func:`read_motive_csv`
adds the file I/O; :class:`MotiveCsvSource` is the :class:`~swarm.mocap.source.PoseSource`.
All poses leave this module in the world frame (Z-up, metres, [w, x, y, z]) via
:mod:`swarm.mocap.axes`.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Hashable, Iterator, Mapping, Sequence

import numpy as np

from swarm.errors import ConfigError
from swarm.mocap import axes
from swarm.mocap.source import PoseFrame
from swarm.mocap.synthetic import frames_from_arrays

#: Kind-row labels of the per-body marker error column (1.21 says the former, 1.22+ the latter).
MARKER_ERROR_KINDS = ("Error Per Marker", "Mean Marker Error")
RIGID_BODY = "Rigid Body"


@dataclass(frozen=True)
class MotiveTake:
    """A parsed Motive export; every array is already in the world frame (Z-up, metres).

    positions[name] (n, 3), quaternions[name] (n, 4) [w, x, y, z], valid[name] (n,) bool:
    lost frames have valid False and NaN pose. marker_error[name] (n,) metres (NaN if absent).
    `length_units` and `up_axis` are those of the file (what was converted from).
    """

    path: str
    metadata: dict[str, str]
    format_version: str
    rotation_type: str  # "quaternion" | "euler"
    euler_order: str | None  # e.g. "XYZ" for Euler exports, None for quaternions
    length_units: str  # "m" | "cm" | "mm"
    up_axis: str  # "y" | "z"
    frame_rate: float | None  # Export Frame Rate (else Capture Frame Rate), Hz
    body_names: tuple[str, ...]
    frame_numbers: np.ndarray  # (n,) int64
    times: np.ndarray  # (n,) s, as written in the file
    positions: dict[str, np.ndarray]
    quaternions: dict[str, np.ndarray]
    valid: dict[str, np.ndarray]
    marker_error: dict[str, np.ndarray]

    @property
    def n_frames(self) -> int:
        return int(self.frame_numbers.shape[0])

    def lost_counts(self) -> dict[str, int]:
        """Number of frames in which each rigid body is lost."""
        return {name: int((~v).sum()) for name, v in self.valid.items()}


@dataclass
class _BodyColumns:
    """Where one rigid body's cells are: axis label -> column, per kind."""

    name: str
    rotation: dict[str, int] = field(default_factory=dict)
    position: dict[str, int] = field(default_factory=dict)
    error: int | None = None
    last: int = -1  # last column seen, to catch a second body of the same name


def _cell(row: Sequence[str], c: int) -> str:
    return row[c].strip() if c < len(row) else ""


def _blank(row: Sequence[str]) -> bool:
    return all(not cell.strip() for cell in row)


def _parse_metadata(row: Sequence[str]) -> dict[str, str]:
    meta: dict[str, str] = {}
    for k in range(0, len(row) - 1, 2):
        key = row[k].strip()
        if key:
            meta[key] = row[k + 1].strip()
    return meta


def _find_axis_row(rows: Sequence[Sequence[str]], source: str) -> tuple[int, int, int]:
    """(row index, Frame column, Time column) of the `Frame,Time,...` header row."""
    for r in range(1, min(len(rows), 30)):
        cells = [c.strip() for c in rows[r]]
        if "Frame" in cells:
            frame_col = cells.index("Frame")
            for c, cell in enumerate(cells):
                if cell == "Time" or cell.startswith("Time ("):
                    return r, frame_col, c
            raise ConfigError(f"{source}: row {r + 1}: header row has 'Frame' but no 'Time' column")
    raise ConfigError(f"{source}: no 'Frame,Time,...' header row; not a Motive CSV export with headers")


def _header_rows(rows: Sequence[Sequence[str]], axis_row: int, source: str) -> tuple[int, int, int]:
    """(Type row, Name row, kind row) indices, from the labelled (1.23) or unlabelled layout."""
    above = [r for r in range(1, axis_row) if not _blank(rows[r])]
    labels: dict[str, int] = {}
    for r in above:
        for cell in rows[r][:3]:
            if cell.strip() in ("Type", "Name", "ID"):
                labels[cell.strip()] = r
    if "Type" in labels and "Name" in labels:
        type_row, name_row = labels["Type"], labels["Name"]
    elif len(above) >= 3:
        type_row, name_row = above[0], above[1]
    else:
        raise ConfigError(
            f"{source}: header rows Type / Name / (Rotation|Position) missing above row {axis_row + 1}; "
            "export with 'Header information' enabled"
        )
    kind_row = axis_row - 1
    if kind_row in (type_row, name_row) or _blank(rows[kind_row]):
        raise ConfigError(f"{source}: row {kind_row + 1}: expected the Rotation/Position header row")
    return type_row, name_row, kind_row


def _body_columns(
    rows: Sequence[Sequence[str]], type_row: int, name_row: int, kind_row: int, axis_row: int, source: str
) -> list[_BodyColumns]:
    """The rigid bodies of the header, in file order, with their columns (markers skipped)."""
    ncols = max(len(rows[r]) for r in (type_row, name_row, kind_row, axis_row))
    found: dict[str, _BodyColumns] = {}
    for c in range(ncols):
        if _cell(rows[type_row], c) != RIGID_BODY:
            continue
        name = _cell(rows[name_row], c)
        if not name:
            raise ConfigError(f"{source}: row {name_row + 1}, column {c + 1}: rigid body column without a name")
        body = found.setdefault(name, _BodyColumns(name, last=c - 1))
        if c - body.last > 1:
            raise ConfigError(f"{source}: row {name_row + 1}, column {c + 1}: a second rigid body named {name!r}")
        body.last = c
        kind = _cell(rows[kind_row], c)
        axis = _cell(rows[axis_row], c)
        if kind in ("Rotation", "Position"):
            block = body.rotation if kind == "Rotation" else body.position
            if axis in block:
                raise ConfigError(f"{source}: column {c + 1}: rigid body {name!r} has two {kind} {axis} columns")
            block[axis] = c
        elif kind in MARKER_ERROR_KINDS:
            body.error = c
    return list(found.values())


def _rotation_kind(bodies: Sequence[_BodyColumns], meta: dict[str, str], source: str) -> tuple[str, str | None]:
    """('quaternion', None) or ('euler', order-from-header-or-None), checked against the columns."""
    declared = meta.get("Rotation Type", "").strip()
    if declared:
        if declared.lower() == "quaternion":
            kind, order = "quaternion", None
        elif declared.upper() in axes.EULER_ORDERS:
            kind, order = "euler", declared.upper()
        else:
            raise ConfigError(
                f"{source}: unsupported Rotation Type {declared!r} "
                f"(supported: Quaternion, {', '.join(axes.EULER_ORDERS)})"
            )
    else:
        kind, order = None, None
    for b in bodies:
        labels = set(b.rotation)
        if labels == {"X", "Y", "Z", "W"}:
            found = "quaternion"
        elif labels == {"X", "Y", "Z"}:
            found = "euler"
        else:
            raise ConfigError(
                f"{source}: rigid body {b.name!r}: unsupported rotation columns "
                f"{','.join(sorted(labels)) or 'none'} (need X,Y,Z,W quaternion or X,Y,Z Euler)"
            )
        if kind is None:
            kind = found
        elif found != kind:
            raise ConfigError(
                f"{source}: rigid body {b.name!r} has {found} rotation columns but the file says {kind}"
            )
        if set(b.position) != {"X", "Y", "Z"}:
            raise ConfigError(f"{source}: rigid body {b.name!r}: needs Position X,Y,Z columns")
    return kind or "quaternion", order


def _floats(data: Sequence[Sequence[str]], c: int, row_no: Sequence[int], source: str) -> np.ndarray:
    """Column c of the data rows as floats; empty or missing cells are NaN.

    row_no[k] is the 0-based file row of data[k], for the error message.
    """
    try:
        return np.array([float(row[c]) if c < len(row) and row[c].strip() else np.nan for row in data], dtype=float)
    except ValueError:
        for k, row in enumerate(data):
            cell = _cell(row, c)
            if cell:
                try:
                    float(cell)
                except ValueError:
                    raise ConfigError(
                        f"{source}: row {row_no[k] + 1}, column {c + 1}: {cell!r} is not a number"
                    ) from None
        raise  # pragma: no cover - unreachable


def parse_motive_rows(
    rows: Sequence[Sequence[str]],
    source: str = "<motive csv>",
    up_axis: str | None = None,
    units: str | None = None,
    euler_order: str | None = None,
) -> MotiveTake:
    """Parse the csv rows of a Motive export into a :class:`MotiveTake` (world frame).

    up_axis: axes of the file, 'y' (Motive's default, assumed if None) or 'z'.
    units: 'm' | 'cm' | 'mm' overrides the header's `Length Units`; required if it is absent.
    euler_order: order of Euler exports; overrides the header's `Rotation Type` order; default
    :data:`swarm.mocap.axes.DEFAULT_EULER_ORDER` ('XYZ').
    Raises ConfigError (one line naming `source`, and row/column where it applies).
    """
    if not rows or not rows[0] or rows[0][0].strip().lstrip("\ufeff") != "Format Version":
        raise ConfigError(f"{source}: not a Motive CSV export (first cell is not 'Format Version')")
    meta = _parse_metadata([rows[0][0].strip().lstrip("\ufeff")] + list(rows[0][1:]))

    try:
        up = axes.check_up_axis(up_axis if up_axis is not None else axes.DEFAULT_UP_AXIS)
    except ValueError as exc:
        raise ConfigError(f"{source}: {exc}") from None

    if units is not None:
        unit = axes.unit_key(str(units))
        if unit is None:
            raise ConfigError(f"{source}: units must be m, cm or mm, not {units!r}")
    elif meta.get("Length Units"):
        unit = axes.unit_key(meta["Length Units"])
        if unit is None:
            raise ConfigError(f"{source}: unsupported Length Units {meta['Length Units']!r} "
                              "(need Meters, Centimeters or Millimeters)")
    else:
        raise ConfigError(f"{source}: header has no 'Length Units'; set units to m or mm")

    axis_row, frame_col, time_col = _find_axis_row(rows, source)
    type_row, name_row, kind_row = _header_rows(rows, axis_row, source)
    bodies = _body_columns(rows, type_row, name_row, kind_row, axis_row, source)
    if not bodies:
        raise ConfigError(f"{source}: no rigid bodies in the file (export with 'Rigid Bodies' enabled)")
    rot_kind, header_order = _rotation_kind(bodies, meta, source)
    order: str | None = None
    if rot_kind == "euler":
        try:
            order = axes.check_euler_order(euler_order or header_order or axes.DEFAULT_EULER_ORDER)
        except ValueError as exc:
            raise ConfigError(f"{source}: {exc}") from None

    first = axis_row + 1
    data_idx = [r for r in range(first, len(rows)) if not _blank(rows[r])]
    data = [rows[r] for r in data_idx]
    row_no = data_idx

    frames = np.empty(len(data), dtype=np.int64)
    for k, row in enumerate(data):
        cell = _cell(row, frame_col)
        try:
            frames[k] = int(cell)
        except ValueError:
            raise ConfigError(f"{source}: row {row_no[k] + 1}, column {frame_col + 1}: "
                              f"frame number {cell!r} is not an integer") from None
    times = _floats(data, time_col, data_idx, source)
    if np.isnan(times).any():
        k = int(np.flatnonzero(np.isnan(times))[0])
        raise ConfigError(f"{source}: row {row_no[k] + 1}, column {time_col + 1}: empty time")
    if len(frames) > 1:
        bad = np.flatnonzero(np.diff(frames) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise ConfigError(f"{source}: row {row_no[k] + 1}: frame number {frames[k]} does not increase")
        bad = np.flatnonzero(np.diff(times) < 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise ConfigError(f"{source}: row {row_no[k] + 1}: time {times[k]} goes backwards")

    def col(c: int) -> np.ndarray:
        return _floats(data, c, data_idx, source)

    n = len(data)
    positions, quaternions, valid, errors = {}, {}, {}, {}
    for b in bodies:
        p_src = np.stack([col(b.position[a]) for a in "XYZ"], axis=-1).reshape(n, 3)
        if rot_kind == "quaternion":
            raw = np.stack([col(b.rotation[a]) for a in "XYZW"], axis=-1).reshape(n, 4)
            ok = np.isfinite(p_src).all(axis=1) & np.isfinite(raw).all(axis=1)
            raw[~ok] = np.nan
            q_src = axes.xyzw_to_wxyz(raw)
        else:
            ang = np.stack([col(b.rotation[a]) for a in "XYZ"], axis=-1).reshape(n, 3)
            ok = np.isfinite(p_src).all(axis=1) & np.isfinite(ang).all(axis=1)
            ang[~ok] = np.nan
            q_src = axes.euler_to_quat(ang, order or axes.DEFAULT_EULER_ORDER).reshape(n, 4)
        p_src[~ok] = np.nan  # a partly empty pose is lost as a whole; no inf arithmetic
        p = axes.position_to_world(p_src, up, unit)
        q = axes.quat_to_world(q_src, up)
        p[~ok] = np.nan
        q[~ok] = np.nan
        positions[b.name], quaternions[b.name], valid[b.name] = p, q, ok
        errors[b.name] = (
            col(b.error) * axes.UNIT_SCALE[unit] if b.error is not None else np.full(n, np.nan)
        )

    rate = None
    for key in ("Export Frame Rate", "Capture Frame Rate"):
        try:
            rate = float(meta[key])
            break
        except (KeyError, ValueError):
            continue

    return MotiveTake(
        path=source,
        metadata=meta,
        format_version=meta.get("Format Version", ""),
        rotation_type=rot_kind,
        euler_order=order,
        length_units=unit,
        up_axis=up,
        frame_rate=rate,
        body_names=tuple(b.name for b in bodies),
        frame_numbers=frames,
        times=times,
        positions=positions,
        quaternions=quaternions,
        valid=valid,
        marker_error=errors,
    )


def read_rows(path: str | Path) -> list[list[str]]:
    """The csv rows of a file; ConfigError (one line) if it cannot be read."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # Motive writes names in the Windows code page
    try:
        return list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise ConfigError(f"{path}: not a readable CSV file: {exc}") from None


def read_motive_csv(
    path: str | Path, up_axis: str | None = None, units: str | None = None, euler_order: str | None = None
) -> MotiveTake:
    """Read and parse a Motive CSV export (see :func:`parse_motive_rows`)."""
    return parse_motive_rows(read_rows(path), str(path), up_axis=up_axis, units=units, euler_order=euler_order)


class MotiveCsvSource:
    """Replays a Motive CSV export as :class:`~swarm.mocap.source.PoseFrame` objects.

    bodies: {agent_id: rigid body name}: the bodies to replay (each checked to be in the file);
    None: every rigid body of the file. Frames are keyed by rigid body name, like the live
    sources (`swarm.mocap.live`); `self.bodies` keeps the agent -> name map. The whole file is
    parsed (and checked) on construction; frame times are the file's `Time` column.
    """

    def __init__(
        self,
        path: str | Path,
        bodies: Mapping[Hashable, str] | None = None,
        up_axis: str | None = None,
        units: str | None = None,
        euler_order: str | None = None,
    ) -> None:
        self.path = str(path)
        self.take = read_motive_csv(path, up_axis=up_axis, units=units, euler_order=euler_order)
        self.bodies = select_bodies(self.take, bodies)
        self.closed = False

    def __iter__(self) -> Iterator[PoseFrame]:
        take = self.take
        frames = frames_from_arrays(
            take.times,
            {name: take.positions[name] for name in self.bodies.values()},
            {name: take.quaternions[name] for name in self.bodies.values()},
            {name: take.valid[name] for name in self.bodies.values()},
            take.frame_numbers,
        )
        for frame in frames:
            if self.closed:
                return
            yield frame

    def __len__(self) -> int:
        return self.take.n_frames

    def close(self) -> None:
        """The file was read whole on construction; this only stops iteration."""
        self.closed = True


def select_bodies(take: MotiveTake, bodies: Mapping[Hashable, str] | None) -> dict[Hashable, str]:
    """Check an {agent_id: rigid body name} map against the take; ConfigError naming what is missing."""
    if bodies is None:
        return {name: name for name in take.body_names}
    seen: dict[str, Hashable] = {}
    for agent, name in bodies.items():
        if name not in take.body_names:
            raise ConfigError(
                f"{take.path}: rigid body {name!r} (agent {agent}) is not in the file; "
                f"it has: {', '.join(take.body_names)}"
            )
        if name in seen:
            raise ConfigError(f"{take.path}: rigid body {name!r} is mapped to two agents ({seen[name]} and {agent})")
        seen[name] = agent
    return dict(bodies)

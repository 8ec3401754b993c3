"""The deployment sections of a config file: `vehicles`, `sitl` and `signing` (docs/config.md).

`vehicles` says how the ground station reaches each agent's vehicle (sysid, MAVLink endpoint in
pymavlink syntax, mocap rigid body, rigid-body -> vehicle-body rotation); `sitl` describes the
simulated swarm that `swarm sitl` runs behind those endpoints; `signing` names where the MAVLink 2
secret key comes from (an environment variable or a file; the key itself is never in the file).
:func:`swarm.config.load.load_sitl_spec` turns a file into the `sitl.spec.SitlSpec` the SITL runs
(a file for `swarm sitl` needs `vehicles`; `formation` and `control` are optional there).
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm.config.schema import Ctx, agent_id, as_float, as_vector, check_keys, int_in, positive
from swarm.errors import ConfigError

ENDPOINT_RE = re.compile(r"^(udpout|udpin|udp|tcp|tcpin):([A-Za-z0-9_.\-]+):(\d{1,5})$")
SERIAL_RE = re.compile(r"^(/dev/[\w./\-]+|COM\d+)(,(\d+))?$")


@dataclass(frozen=True)
class VehicleLink:
    """`vehicles.<id>`: one agent's vehicle."""

    agent: str
    sysid: int
    compid: int
    mavlink: str  # pymavlink connection string
    rigid_body: str
    body_rotation: np.ndarray  # (4,) [w, x, y, z]: the vehicle body (FLU) axes expressed in the rigid body's
    baud: int | None = None
    heading_offset_deg: float = 0.0  # expected angle of the vehicle's NED frame from the world (pre-flight check)

    @property
    def udp_port(self) -> int | None:
        m = ENDPOINT_RE.match(self.mavlink)
        return int(m.group(3)) if m and m.group(1).startswith("udp") else None

    @property
    def udp_host(self) -> str | None:
        m = ENDPOINT_RE.match(self.mavlink)
        return m.group(2) if m else None


@dataclass(frozen=True)
class SigningConfig:
    """`signing`: where the key comes from. :meth:`key` reads it (never logged)."""

    key_env: str | None
    key_file: Path | None
    source: str = ""  # the config file, for error messages

    def key(self) -> bytes:
        from sitl.mavlink_face import signing_key_from_text

        where = f"{self.source}: " if self.source else ""
        if self.key_env is not None:
            text = os.environ.get(self.key_env)
            if not text:
                raise ConfigError(f"{where}signing.key_env: environment variable {self.key_env} is not set")
        else:
            try:
                text = self.key_file.read_text()
            except (OSError, UnicodeDecodeError) as exc:
                why = getattr(exc, "strerror", None) or "not a text file"
                raise ConfigError(f"{where}signing.key_file: cannot read {self.key_file}: {why}") from None
        if not text.strip():
            raise ConfigError(f"{where}signing: the key is empty")
        return signing_key_from_text(text)

    def redacted(self) -> dict[str, str]:
        return {"key_env": self.key_env} if self.key_env else {"key_file": str(self.key_file)}


def _formation_ids(top: dict[str, Any]) -> list[str] | None:
    f = top.get("formation")
    if isinstance(f, dict) and isinstance(f.get("agents"), list):
        return [str(a).strip() for a in f["agents"]]
    return None


def parse_endpoint(ctx: Ctx, where: str, v: Any) -> str:
    if not isinstance(v, str) or not v.strip():
        raise ctx.fail(where, f"expected a MAVLink endpoint like udpout:127.0.0.1:14560, got {v!r}")
    s = v.strip()
    m = ENDPOINT_RE.match(s)
    if m:
        if not 1 <= int(m.group(3)) <= 65535:
            raise ctx.fail(where, f"port {m.group(3)} out of range 1..65535")
        return s
    if SERIAL_RE.match(s):
        return s
    raise ctx.fail(where, f"{s!r} is not a pymavlink endpoint (udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, "
                          "or a serial device such as /dev/ttyUSB0)")


def parse_vehicles(obj: Any, ctx: Ctx, top: dict[str, Any]) -> dict[str, VehicleLink]:
    from swarm.core.rotations import quat_from_axis_angle

    if not isinstance(obj, dict) or not obj:
        raise ctx.fail("vehicles", "expected a mapping {agent id: {sysid, mavlink, rigid_body}}")
    ids = _formation_ids(top)
    out: dict[str, VehicleLink] = {}
    for key, v in obj.items():
        a = agent_id(ctx, f"vehicles.{key}", key)
        w = f"vehicles.{a}"
        if ids is not None and a not in ids:
            raise ctx.fail(w, f"unknown agent {a} (agents: {', '.join(ids)})")
        d = check_keys(ctx, w, v, {"sysid", "mavlink", "rigid_body"}, {"compid", "baud", "body_rotation", "heading_offset_deg"})
        sysid = int_in(ctx, f"{w}.sysid", d["sysid"], 1, 254)
        compid = int_in(ctx, f"{w}.compid", d.get("compid", 1), 1, 255)
        ep = parse_endpoint(ctx, f"{w}.mavlink", d["mavlink"])
        baud = None
        if "baud" in d:
            baud = int_in(ctx, f"{w}.baud", d["baud"], 1200, 12_000_000)
        rb = d["rigid_body"]
        if not isinstance(rb, (str, int)) or not str(rb).strip():
            raise ctx.fail(f"{w}.rigid_body", f"expected a rigid body name, got {rb!r}")
        rot = d.get("body_rotation", [1.0, 0.0, 0.0, 0.0])
        if isinstance(rot, (int, float)) and not isinstance(rot, bool):
            q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), math.radians(float(rot)))
        else:
            q = as_vector(ctx, f"{w}.body_rotation", rot, (4,))
            nq = float(np.linalg.norm(q))
            if abs(nq - 1.0) > 1e-3:
                raise ctx.fail(f"{w}.body_rotation", f"quaternion [w, x, y, z] must have norm 1, got {nq:.6g}")
            q = q / nq
        hdg = as_float(ctx, f"{w}.heading_offset_deg", d.get("heading_offset_deg", 0.0))
        out[a] = VehicleLink(a, sysid, compid, ep, str(rb).strip(), np.asarray(q, float).reshape(4), baud, hdg)
    if ids is not None:
        missing = [a for a in ids if a not in out]
        if missing:
            raise ctx.fail("vehicles", f"no vehicle for agent(s) {', '.join(missing)}")
    for what, getter in (("sysid", lambda x: x.sysid), ("mavlink endpoint", lambda x: x.mavlink),
                         ("rigid_body", lambda x: x.rigid_body)):
        seen: dict[Any, str] = {}
        for a, x in out.items():
            k = getter(x)
            if k in seen:
                raise ctx.fail(f"vehicles.{a}", f"{what} {k} is also used by vehicle {seen[k]}")
            seen[k] = a
    return out


def parse_signing(obj: Any, ctx: Ctx, top: dict[str, Any]) -> SigningConfig:
    d = check_keys(ctx, "signing", obj, set(), {"key_env", "key_file"})
    if ("key_env" in d) == ("key_file" in d):
        raise ctx.fail("signing", "give exactly one of key_env (an environment variable) or key_file")
    if "key_env" in d:
        if not isinstance(d["key_env"], str) or not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", d["key_env"]):
            raise ctx.fail("signing.key_env", f"expected an environment variable name, got {d['key_env']!r}")
        return SigningConfig(d["key_env"], None, ctx.path)
    if not isinstance(d["key_file"], str):
        raise ctx.fail("signing.key_file", f"expected a path, got {d['key_file']!r}")
    p = Path(d["key_file"]).expanduser()
    if not p.is_absolute():
        p = Path(ctx.path).parent / p
    return SigningConfig(None, p, ctx.path)


# --- sitl ---------------------------------------------------------------------------------------

SITL_KEYS = {"airframe", "gains", "velocity_integral", "physics_rate", "start", "start_yaw_deg", "heading_offset_deg",
             "velocity_bias", "noise", "wind", "battery", "origin", "params", "gcs_stream", "faults", "natnet",
             "truth", "truth_rate", "reboot_duration", "fuse_vision", "emulate_gps", "seed"}
WIND_KEYS = {"mean", "sigma", "length_scales", "airspeed_floor", "fixed_airspeed", "per_vehicle", "gusts", "seed"}
NATNET_KEYS = {"rate", "command_port", "data_port", "host", "up_axis", "noise_position", "noise_rotation", "latency",
               "drop", "occlusions", "version", "multicast"}


@dataclass(frozen=True)
class SitlSection:
    """`sitl:` as validated; :func:`build_sitl_spec` combines it with `vehicles`."""

    raw: dict[str, Any]


def _bool(ctx: Ctx, where: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ctx.fail(where, f"expected true or false, got {v!r}")
    return v


def _per_agent(ctx: Ctx, where: str, v: Any, ids: list[str], parse, default):
    """A value for all agents, or a mapping {agent id: value} (others get ``default``)."""
    if isinstance(v, dict):
        out = {a: default for a in ids}
        for k, x in v.items():
            a = agent_id(ctx, f"{where}.{k}", k)
            if a not in ids:
                raise ctx.fail(f"{where}.{k}", f"unknown vehicle {a} (vehicles: {', '.join(ids)})")
            out[a] = parse(f"{where}.{a}", x)
        return out
    val = parse(where, v)
    return {a: val for a in ids}


def _parse_wind(ctx: Ctx, obj: Any, ids: list[str]):
    from sitl.config import GustConfig, WindConfig

    d = check_keys(ctx, "sitl.wind", obj, set(), WIND_KEYS)
    kw: dict[str, Any] = {}
    for k in ("mean", "sigma", "length_scales"):
        if k in d:
            vec = as_vector(ctx, f"sitl.wind.{k}", d[k])
            if k != "mean" and np.any(vec < 0 if k == "sigma" else vec <= 0):
                raise ctx.fail(f"sitl.wind.{k}", "must be >= 0" if k == "sigma" else "must be > 0")
            kw[k] = tuple(vec)
    if "airspeed_floor" in d:
        kw["airspeed_floor"] = positive(ctx, "sitl.wind.airspeed_floor", d["airspeed_floor"])
    if d.get("fixed_airspeed") is not None:
        kw["fixed_airspeed"] = positive(ctx, "sitl.wind.fixed_airspeed", d["fixed_airspeed"])
    if "per_vehicle" in d:
        kw["per_vehicle"] = _bool(ctx, "sitl.wind.per_vehicle", d["per_vehicle"])
    if "seed" in d:
        kw["seed"] = int_in(ctx, "sitl.wind.seed", d["seed"], 0, 2**31 - 1)
    gusts = []
    for k, g in enumerate(d.get("gusts", []) or []):
        w = f"sitl.wind.gusts[{k}]"
        gd = check_keys(ctx, w, g, {"t0", "duration", "amplitude"}, {"shape", "vehicles"})
        shape = gd.get("shape", "pulse")
        if shape not in ("pulse", "ramp"):
            raise ctx.fail(f"{w}.shape", f"must be pulse or ramp, got {shape!r}")
        veh = None
        if gd.get("vehicles") is not None:
            if not isinstance(gd["vehicles"], list):
                raise ctx.fail(f"{w}.vehicles", "expected a list of vehicle ids")
            veh = []
            for j, a in enumerate(gd["vehicles"]):
                aid = agent_id(ctx, f"{w}.vehicles[{j}]", a)
                if aid not in ids:
                    raise ctx.fail(f"{w}.vehicles[{j}]", f"unknown vehicle {aid}")
                veh.append(ids.index(aid))
        gusts.append(GustConfig(t0=as_float(ctx, f"{w}.t0", gd["t0"]), duration=positive(ctx, f"{w}.duration",
                                gd["duration"]), amplitude=tuple(as_vector(ctx, f"{w}.amplitude", gd["amplitude"])),
                                shape=shape, vehicles=veh))
    kw["gusts"] = tuple(gusts)
    return WindConfig(**kw)


def _parse_natnet(ctx: Ctx, obj: Any, bodies: list[str]):
    from sitl.spec import NatNetSpec

    if obj is False:
        return None
    d = check_keys(ctx, "sitl.natnet", {} if obj in (None, True) else obj, set(), NATNET_KEYS)
    kw: dict[str, Any] = {}
    if "rate" in d:
        r = positive(ctx, "sitl.natnet.rate", d["rate"])
        if r > 360:
            raise ctx.fail("sitl.natnet.rate", f"at most 360 Hz, got {r:g}")
        kw["rate_hz"] = r
    for k in ("command_port", "data_port"):
        if k in d:
            kw[k] = int_in(ctx, f"sitl.natnet.{k}", d[k], 1, 65535)
    if "host" in d:
        kw["host"] = str(d["host"])
    if "up_axis" in d:
        if d["up_axis"] not in ("y", "z"):
            raise ctx.fail("sitl.natnet.up_axis", f"must be y or z, got {d['up_axis']!r}")
        kw["up_axis"] = d["up_axis"]
    for k, f in (("noise_position", "noise_pos"), ("noise_rotation", "noise_rot"), ("latency", "latency")):
        if k in d:
            x = as_float(ctx, f"sitl.natnet.{k}", d[k])
            if x < 0:
                raise ctx.fail(f"sitl.natnet.{k}", "must be >= 0")
            kw[f] = x
    if "drop" in d:
        x = as_float(ctx, "sitl.natnet.drop", d["drop"])
        if not 0 <= x <= 1:
            raise ctx.fail("sitl.natnet.drop", "a probability in [0, 1]")
        kw["drop_prob"] = x
    if "version" in d:
        if str(d["version"]) not in ("4.1", "3.1"):
            raise ctx.fail("sitl.natnet.version", f"4.1 or 3.1, got {d['version']!r}")
        kw["version"] = str(d["version"])
    if "multicast" in d:
        kw["multicast"] = _bool(ctx, "sitl.natnet.multicast", d["multicast"])
    occ = []
    for k, o in enumerate(d.get("occlusions", []) or []):
        w = f"sitl.natnet.occlusions[{k}]"
        od = check_keys(ctx, w, o, {"body", "from", "to"})
        if str(od["body"]) not in bodies:
            raise ctx.fail(f"{w}.body", f"unknown rigid body {od['body']!r} (bodies: {', '.join(bodies)})")
        t0, t1 = as_float(ctx, f"{w}.from", od["from"]), as_float(ctx, f"{w}.to", od["to"])
        if t1 <= t0:
            raise ctx.fail(w, "to must be after from")
        occ.append((str(od["body"]), t0, t1))
    kw["occlusions"] = tuple(occ)
    return NatNetSpec(**kw)


def parse_sitl(obj: Any, ctx: Ctx, top: dict[str, Any]) -> SitlSection:
    """Validate `sitl:` against `vehicles:` (done fully by :func:`build_sitl_spec`)."""
    if "vehicles" not in top:
        raise ctx.fail("sitl", "needs a vehicles section (one entry per simulated vehicle)")
    vehicles = parse_vehicles(top["vehicles"], ctx, top)
    build_sitl_spec(ctx, obj, vehicles, top)
    return SitlSection(obj if isinstance(obj, dict) else {})


def build_sitl_spec(ctx: Ctx, obj: Any, vehicles: dict[str, VehicleLink], top: dict[str, Any], signing_key=None):
    from sitl.config import Airframe, PidGains
    from sitl.spec import LinkFaults, SitlSpec, VehicleSpec

    d = check_keys(ctx, "sitl", obj if obj is not None else {}, set(), SITL_KEYS)
    ids = list(vehicles)
    for a, v in vehicles.items():
        if not (v.mavlink.startswith("udpout:") and v.udp_host in ("127.0.0.1", "localhost")):
            raise ctx.fail(f"vehicles.{a}.mavlink", f"the SITL serves udpout:127.0.0.1:PORT endpoints, got {v.mavlink!r}")
    kw: dict[str, Any] = {}
    for k in ("airframe", "gains"):
        if k in d:
            try:
                (Airframe if k == "airframe" else PidGains).load(str(d[k]))
            except (FileNotFoundError, KeyError, ValueError, TypeError) as exc:
                raise ctx.fail(f"sitl.{k}", f"cannot load {d[k]!r}: {exc}") from None
            kw[k] = str(d[k])
    if "velocity_integral" in d:
        kw["velocity_integral"] = _bool(ctx, "sitl.velocity_integral", d["velocity_integral"])
    if "physics_rate" in d:
        r = positive(ctx, "sitl.physics_rate", d["physics_rate"])
        if r < 500 or abs(r / 500 - round(r / 500)) > 1e-9:
            raise ctx.fail("sitl.physics_rate", f"must be a multiple of 500 Hz (>= 500), got {r:g}")
        kw["physics_rate_hz"] = r
    # start positions: sitl.start, else simulation.initial's x, y on the floor, else a 0.5 m grid
    starts: dict[str, np.ndarray] = {}
    sim_init = (top.get("simulation") or {}).get("initial") if isinstance(top.get("simulation"), dict) else None
    if "start" in d:
        sd = d["start"]
        if not isinstance(sd, dict):
            raise ctx.fail("sitl.start", "expected a mapping {vehicle id: [x, y] or [x, y, z]}")
        for k, x in sd.items():
            a = agent_id(ctx, f"sitl.start.{k}", k)
            if a not in ids:
                raise ctx.fail(f"sitl.start.{k}", f"unknown vehicle {a}")
            p = as_vector(ctx, f"sitl.start.{a}", x, (2, 3))
            starts[a] = np.array([p[0], p[1], p[2] if p.size == 3 else 0.0])
            if starts[a][2] < 0:
                raise ctx.fail(f"sitl.start.{a}", "z below the floor")
        missing = [a for a in ids if a not in starts]
        if missing:
            raise ctx.fail("sitl.start", f"no start for vehicle(s) {', '.join(missing)}")
    elif isinstance(sim_init, dict) and all(a in {str(k) for k in sim_init} for a in ids):
        si = {str(k): v for k, v in sim_init.items()}
        for a in ids:
            p = as_vector(ctx, f"simulation.initial.{a}", si[a], (2, 3))
            starts[a] = np.array([p[0], p[1], 0.0])
    else:
        from sitl.vehicles import grid_positions

        g = grid_positions(len(ids))
        starts = {a: g[k] for k, a in enumerate(ids)}
    P = np.array([starts[a] for a in ids])
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            dist = float(np.linalg.norm(P[i, :2] - P[j, :2]))
            if P[i, 2] == 0 and P[j, 2] == 0 and dist < 0.2:
                raise ctx.fail("sitl.start", f"vehicles {ids[i]} and {ids[j]} start {dist:.3f} m apart on the floor "
                                             "(need >= 0.2 m; give sitl.start)")

    def deg(where, x):
        return math.radians(as_float(ctx, where, x))

    yaw0 = _per_agent(ctx, "sitl.start_yaw_deg", d.get("start_yaw_deg", 0.0), ids, deg, 0.0)
    seed = int_in(ctx, "sitl.seed", d.get("seed", 0), 0, 2**31 - 1)
    ho = d.get("heading_offset_deg", {a: vehicles[a].heading_offset_deg for a in ids})
    if ho == "random":
        rng = np.random.default_rng([seed, 3])
        heading = {a: float(rng.uniform(-math.pi, math.pi)) for a in ids}
    else:
        heading = _per_agent(ctx, "sitl.heading_offset_deg", ho, ids, deg, 0.0)
    bias = _per_agent(ctx, "sitl.velocity_bias", d.get("velocity_bias", [0.0, 0.0, 0.0]), ids,
                      lambda w, x: tuple(as_vector(ctx, w, x)), (0.0, 0.0, 0.0))
    if "noise" in d:
        nd = check_keys(ctx, "sitl.noise", d["noise"], set(), {"position", "velocity"})
        for k, f in (("position", "pos_noise"), ("velocity", "vel_noise")):
            if k in nd:
                x = as_float(ctx, f"sitl.noise.{k}", nd[k])
                if x < 0:
                    raise ctx.fail(f"sitl.noise.{k}", "must be >= 0")
                kw[f] = x
    if "wind" in d:
        kw["wind"] = _parse_wind(ctx, d["wind"], ids)
    if "battery" in d:
        bd = check_keys(ctx, "sitl.battery", d["battery"], set(), {"remaining"})
        r = as_float(ctx, "sitl.battery.remaining", bd.get("remaining", 100.0))
        if not 0 < r <= 100:
            raise ctx.fail("sitl.battery.remaining", f"percent in (0, 100], got {r:g}")
        kw["battery_remaining"] = r
    if "origin" in d:
        od = check_keys(ctx, "sitl.origin", d["origin"], {"lat", "lon"}, {"alt"})
        lat, lon = as_float(ctx, "sitl.origin.lat", od["lat"]), as_float(ctx, "sitl.origin.lon", od["lon"])
        if not -89 <= lat <= 89 or not -180 <= lon <= 180:
            raise ctx.fail("sitl.origin", "lat in [-89, 89], lon in [-180, 180]")
        kw["origin"] = (lat, lon, as_float(ctx, "sitl.origin.alt", od.get("alt", 0.0)))
    if "params" in d:
        from sitl.mavlink_face import PARAM_TABLE

        pd = d["params"]
        if not isinstance(pd, dict):
            raise ctx.fail("sitl.params", "expected a mapping {PARAM_NAME: value}")
        params = {}
        for k, x in pd.items():
            if str(k) not in PARAM_TABLE:
                raise ctx.fail(f"sitl.params.{k}", f"unknown parameter (known: {', '.join(sorted(PARAM_TABLE))})")
            val = as_float(ctx, f"sitl.params.{k}", x)
            lo, hi = PARAM_TABLE[str(k)][2:]
            if not lo <= val <= hi:
                raise ctx.fail(f"sitl.params.{k}", f"must be in {lo:g}..{hi:g}, got {val:g}")
            params[str(k)] = val
        kw["params"] = params
    if d.get("gcs_stream") is not None:
        g = d["gcs_stream"]
        m = re.match(r"^(?:udp:|udpout:)?([A-Za-z0-9_.\-]+):(\d{1,5})$", str(g))
        if not m or not 1 <= int(m.group(2)) <= 65535:
            raise ctx.fail("sitl.gcs_stream", f"expected HOST:PORT with a port in 1..65535 (e.g. 127.0.0.1:14550), "
                                              f"got {g!r}")
        kw["gcs_stream"] = (m.group(1), int(m.group(2)))
    links: dict[str, Any] = {a: LinkFaults() for a in ids}
    reboots: dict[str, list[float]] = {a: [] for a in ids}
    if "faults" in d:
        fd = check_keys(ctx, "sitl.faults", d["faults"], set(), {"links", "reboot"})

        def link(where, x):
            ld = check_keys(ctx, where, x, set(), {"loss", "latency", "outage"})
            loss = as_float(ctx, f"{where}.loss", ld.get("loss", 0.0))
            lat = as_float(ctx, f"{where}.latency", ld.get("latency", 0.0))
            if not 0 <= loss <= 1:
                raise ctx.fail(f"{where}.loss", "a probability in [0, 1]")
            if lat < 0:
                raise ctx.fail(f"{where}.latency", "must be >= 0")
            outage = None
            if ld.get("outage") is not None:  # [from, to] simulated s: the link is down in both directions
                o = as_vector(ctx, f"{where}.outage", ld["outage"], (2,))
                if not o[1] > o[0] >= 0:
                    raise ctx.fail(f"{where}.outage", f"[from, to] with 0 <= from < to, got {ld['outage']!r}")
                outage = (float(o[0]), float(o[1]))
            return LinkFaults(loss, lat, outage)

        if "links" in fd:
            lk = fd["links"]  # {loss, latency} for all links, or {vehicle id: {loss, latency}}
            if isinstance(lk, dict) and set(map(str, lk)) <= {"loss", "latency", "outage"}:
                lk = link("sitl.faults.links", lk)
                links = {a: lk for a in ids}
            else:
                links = _per_agent(ctx, "sitl.faults.links", lk, ids, link, LinkFaults())
        for k, r in enumerate(fd.get("reboot", []) or []):
            w = f"sitl.faults.reboot[{k}]"
            rd = check_keys(ctx, w, r, {"vehicle", "at"})
            a = agent_id(ctx, f"{w}.vehicle", rd["vehicle"])
            if a not in ids:
                raise ctx.fail(f"{w}.vehicle", f"unknown vehicle {a}")
            reboots[a].append(positive(ctx, f"{w}.at", rd["at"]))
    bodies = [vehicles[a].rigid_body for a in ids]
    if "natnet" in d:
        kw["natnet"] = _parse_natnet(ctx, d["natnet"], bodies)
    if d.get("truth") is not None:
        if not isinstance(d["truth"], str):
            raise ctx.fail("sitl.truth", f"expected a CSV path, got {d['truth']!r}")
        kw["truth_path"] = d["truth"]
    if "truth_rate" in d:
        kw["truth_rate_hz"] = positive(ctx, "sitl.truth_rate", d["truth_rate"])
    if "reboot_duration" in d:
        kw["reboot_duration"] = positive(ctx, "sitl.reboot_duration", d["reboot_duration"])
    for k in ("fuse_vision", "emulate_gps"):
        if k in d:
            kw[k] = _bool(ctx, f"sitl.{k}", d[k])
    specs = tuple(
        VehicleSpec(name=a, sysid=vehicles[a].sysid, compid=vehicles[a].compid, port=vehicles[a].udp_port,
                    host="127.0.0.1", rigid_body=vehicles[a].rigid_body, start=tuple(starts[a]), start_yaw=yaw0[a],
                    heading_offset=heading[a], velocity_bias=bias[a], link=links[a], reboot_at=tuple(reboots[a]))
        for a in ids
    )
    return SitlSpec(vehicles=specs, seed=seed, signing_key=signing_key, **kw)

"""Reading a swarm file (TOML): parsed and validated once into :mod:`coordinator.config`'s frozen
dataclasses.

Every problem is a :class:`~coordinator.errors.ConfigError` ``(path, field, reason)`` whose ``str``
is one line: the file, the dotted field (``graph.kind``, ``vehicle[1].connection``; array indices
0-based) and what is wrong (:mod:`coordinator.tomlread`). An unknown key is an error, never a
silent default.

Swarm file::

    name = "paper-triangle"
    altitude_m = 2.0            # altitude held by every vehicle (m, up)
    rate_hz = 50                # law rate (default 50)
    time_base = "wall"          # "vehicle": law, references, mission on the vehicles' clock
                                # (coordinator.runtime.vehicleclock); "wall" (default)
    [graph]                     # kind: chain | directed_cycle | cycle | complete | star |
                                # directed_star | edges
    kind = "directed_cycle"
    leader = 1                  # 1-based vehicle id (default 1)
    # edges = [[1, 2], [2, 3]]  # kind = "edges": pairs (i, j) "i receives from j", 1-based ids
    # directed = true           # kind = "edges" only (default true)
    [formation]
    shape = "triangle"          # triangle | line | v | polygon | circle | grid (SHAPES)
    size_m = 1.0
    rotation_deg = 0.0
    [law]
    kind = "A"                  # "A" (saturated, eqs 23-28) | "B" (xi law, eqs 29-44)
    tilt_max_deg = 18           # bound of every roll/pitch target, (0, 45] deg (default: the
                                # autopilot profile's, gains.PROFILE_TILT_MAX_RAD; the paper's 18)
    [law.a]                     # any LawAGains field
    [law.b]                     # any LawBGains field
    [fence]                     # where the swarm may fly (defaults shown)
    altitude_min_m = 0.5        # m, up; altitude_m and every takeoff inside [min, max]
    altitude_max_m = 50.0
    radius_m = 100.0            # horizontal, about the origin; every vehicle's target inside
    [frame]                     # one swarm frame (coordinator/law/geodesy.py; defaults shown)
    kind = "global_origin"      # each vehicle's LOCAL_POSITION_NED through its own origin
                                # (GPS_GLOBAL_ORIGIN); "shared_local": the vehicles really share
                                # one local frame (motion capture, RTK base), used as reported
    # origin = [47.397742, 8.545594, 488.0]  # lat deg, lon deg, alt m; default: vehicle 1's
                                # own origin, placed at its initial_pos_ned_m (north, east)
    vertical = "own_origin"     # down = height above each vehicle's own origin; "swarm": the
                                # origins' heights are trusted (RTK, surveyed)
    max_origin_offset_m = 5000.0  # a vehicle origin farther from the swarm's is refused
    [zenoh]
    config = "../zenoh/loopback.json5"   # relative to this file; must exist
    [[vehicle]]                 # one per vehicle, ids 1..N in order
    id = 1
    system_id = 1
    connection = "udpin:127.0.0.1:14540"
    autopilot = "auto"          # auto | px4 | ardupilot
    initial_pos_ned_m = [0.0, 0.1, 0.0]
    hover_thrust = 0.5          # optional override; default: the autopilot's own, read at
                                # connect (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER)
    velocity_source = "auto"    # horizontal velocity the law damps on: "autopilot" (its
                                # LOCAL_POSITION_NED vx, vy) | "position" (the filtered derivative
                                # of its position, coordinator.link.posvel) | "auto" (default:
                                # the autopilot profile's, VELOCITY_SOURCE_DEFAULTS)

Mission files are :mod:`coordinator.mission.file`'s (they name a swarm file).

References are in the paper's horizontal axes (x north, y east), metres.

Vehicles and their links: ``system_id`` is MAVLink's system id, a u8 on the wire, so 1..255 (0 is
the broadcast address, never a vehicle's), and not the coordinator's own ``gcs_system_id`` (top
level, default 255: MAVLink's convention for a ground station). Above 254 vehicles ids must repeat,
so a vehicle is identified by its link (``connection``) and its system id together, not by the
system id alone (issue #4): a system id may repeat across vehicles whose connections differ, while
the same ``(connection, system_id)`` pair twice is refused -- one link tells its vehicles apart
only by system id. Several vehicles behind one link are legitimate MAVLink (a router), but the
coordinator opens one socket per vehicle, so two vehicles that would bind the same
``udpin:``/``udp:`` address (same port, same host or a wildcard host) are refused too; port 0 (bind
any free port) is exempt. Connection strings are compared with the scheme in lower case and
``udp:`` read as ``udpin:``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.config import (
    AUTOPILOTS,
    GRAPH_KINDS,
    LAW_KINDS,
    SHAPES,
    TIME_BASES,
    VELOCITY_SOURCE_DEFAULTS,
    FenceConfig,
    FormationConfig,
    FrameConfig,
    GraphConfig,
    LawConfig,
    SwarmConfig,
    VehicleConfig,
)
from coordinator.errors import ConfigError, FormupError, GainError
from coordinator.law.gains import (
    ADD_ON_GAINS,
    TILT_MAX_DEG_LIMIT,
    LawAGains,
    LawBGains,
    gain_range,
    profile_gains,
    profile_inner,
)
from coordinator.tomlread import Table, read_toml

# ---------------------------------------------------------------------------------------------
# gains tables


def _gains(t: Table, cls: type, validate: Callable[[Any], None], base: Any = None) -> Any:
    base = cls() if base is None else base
    if any(t.has(f.name) for f in fields(cls) if f.name not in ADD_ON_GAINS):
        # own proportional gains: the profile's add-ons (integral, observer) are off for them
        off = cls()
        base = replace(base, **{k: getattr(off, k) for k in ADD_ON_GAINS})
    kwargs = {
        f.name: t.num(f.name, getattr(base, f.name), **gain_range(f.name)) for f in fields(cls)
    }
    t.done()
    gains = cls(**kwargs)
    try:
        validate(gains)
    except GainError as exc:
        raise t.error(exc.gain, exc.reason) from None
    return gains


# ---------------------------------------------------------------------------------------------
# swarm


def _link_key(connection: str) -> str:
    """A connection string in a canonical form for comparisons: stripped, the scheme in lower
    case, ``udp:`` written ``udpin:`` (pymavlink's ``udp:`` listens too); serial paths as given."""
    s = connection.strip()
    scheme, sep, rest = s.partition(":")
    if not sep or s.startswith("/"):
        return s
    scheme = scheme.lower()
    return f"{'udpin' if scheme == 'udp' else scheme}:{rest.strip()}"


def _listen_address(link: str) -> tuple[str, str] | None:
    """``(host, port)`` a canonical ``udpin:`` link binds; None for other links and port 0 (any
    free port: every such vehicle gets its own)."""
    scheme, _, rest = link.partition(":")
    if scheme != "udpin":
        return None
    host, _, port = rest.rpartition(":")
    if port.strip() in ("0", ""):
        return None
    return host.strip().strip("[]").lower(), port.strip()


#: bind hosts meaning every interface: they clash with any host on the same port
_ANY_HOST = ("", "0.0.0.0", "::", "*")


def _signing_key(vt: Table, base_dir: Path | None) -> bytes | None:
    """A vehicle's MAVLink 2 signing key (docs/signing.md): ``signing_key`` = 64 hexadecimal
    digits, or ``signing_key_file`` = a file (relative to the swarm file) holding them or the 32
    raw bytes; None when neither is given."""
    from mavcodec.signing import KEY_LEN, parse_key

    if vt.has("signing_key") and vt.has("signing_key_file"):
        raise vt.error("signing_key", "give signing_key or signing_key_file, not both")
    if vt.has("signing_key"):
        try:
            return parse_key(vt.str("signing_key"))
        except ValueError as e:
            raise vt.error("signing_key", str(e)) from None
    if not vt.has("signing_key_file"):
        return None
    key_path = (base_dir or Path(".")) / vt.str("signing_key_file")
    try:
        raw = key_path.read_bytes()
    except OSError as e:
        raise vt.error("signing_key_file", f"{key_path}: {e.strerror or e}") from None
    if len(raw) == KEY_LEN:
        return raw
    try:
        return parse_key(raw.decode("ascii"))
    except (UnicodeDecodeError, ValueError) as e:
        reason = f"{key_path}: 32 raw bytes or 64 hexadecimal digits expected ({e})"
        raise vt.error("signing_key_file", reason) from None


def parse_swarm(data: Mapping[str, Any], path: str, base_dir: Path | None = None) -> SwarmConfig:
    """Validate a parsed swarm table; ``base_dir`` resolves relative paths (zenoh config)."""
    top = Table(dict(data), path)
    name = top.str("name")
    altitude_m = top.num("altitude_m", positive=True)
    rate_hz = top.num("rate_hz", 50.0, positive=True, max_value=1000.0)
    gcs_sysid = top.int("gcs_system_id", 255, min_value=1)
    time_base = top.str("time_base", "wall", choices=TIME_BASES)
    if gcs_sysid > 255:
        raise top.error("gcs_system_id", f"must be in 1..255 (MAVLink's u8), got {gcs_sysid}")

    vehicles: list[VehicleConfig] = []
    seen_pair: dict[tuple[str, int], int] = {}  # (link, system_id) -> vehicle id
    seen_listen: dict[str, list[tuple[str, int, str]]] = {}  # port -> [(host, id, connection)]
    for k, vt in enumerate(top.tables("vehicle")):
        vid = vt.int("id", min_value=1)
        if vid != k + 1:
            raise vt.error("id", f"vehicle ids must be 1..N in order: expected {k + 1}, got {vid}")
        sysid = vt.int("system_id", min_value=1)
        if sysid > 255:
            raise vt.error(
                "system_id", f"must be in 1..255 (MAVLink's u8; 0 is broadcast), got {sysid}"
            )
        if sysid == gcs_sysid:
            raise vt.error(
                "system_id",
                f"{sysid} is the coordinator's own system id (gcs_system_id; MAVLink keeps 255 "
                "for ground stations): the vehicle's messages and ours could not be told apart",
            )
        conn = vt.str("connection")
        if ":" not in conn:
            raise vt.error(
                "connection", f"expected a pymavlink string like 'udpin:HOST:PORT', got {conn!r}"
            )
        link = _link_key(conn)
        other = seen_pair.get((link, sysid))
        if other is not None:
            raise vt.error(
                "system_id",
                f"vehicles {other} and {vid} both have system_id {sysid} on connection {conn!r}: "
                "a link tells its vehicles apart by system id",
            )
        seen_pair[(link, sysid)] = vid
        listen = _listen_address(link)
        if listen is not None:
            host, port = listen
            same_port = seen_listen.setdefault(port, [])
            for h, other_id, other_conn in same_port:
                if h == host or h in _ANY_HOST or host in _ANY_HOST:
                    raise vt.error(
                        "connection",
                        f"vehicles {other_id} ({other_conn!r}) and {vid} ({conn!r}) listen on the "
                        "same UDP address: the coordinator opens one socket per vehicle, so give "
                        "each vehicle its own port",
                    )
            same_port.append((host, vid, conn))
        autopilot = vt.str("autopilot", "auto", AUTOPILOTS)
        pos = vt.vec("initial_pos_ned_m", 3, [0.0, 0.0, 0.0])
        if pos[2] > 0:
            raise vt.error("initial_pos_ned_m", f"down must be <= 0 (above ground), got {pos[2]:g}")
        hover = (
            vt.num("hover_thrust", positive=True, max_value=1.0) if vt.has("hover_thrust") else None
        )
        key = _signing_key(vt, base_dir)
        vsrc = vt.str("velocity_source", "auto", ("auto", "autopilot", "position"))
        if vsrc == "auto":
            vsrc = VELOCITY_SOURCE_DEFAULTS[autopilot]
        vt.done()
        vehicles.append(VehicleConfig(vid, sysid, conn, autopilot, pos, hover, key, vsrc))  # type: ignore[arg-type]
    if not vehicles:
        raise top.error("vehicle", "at least one [[vehicle]] table is required")
    n = len(vehicles)

    gt = top.table("graph", {})
    kind = gt.str("kind", "directed_cycle", GRAPH_KINDS)
    leader = gt.int("leader", 1, min_value=1)
    if leader > n:
        raise gt.error("leader", f"vehicle id {leader} does not exist (ids are 1..{n})")
    edges: tuple[tuple[int, int], ...] = ()
    directed = True
    if kind == "edges":
        raw = gt.raw("edges")
        if not isinstance(raw, list) or not raw:
            raise gt.error("edges", "expected a non-empty array of [i, j] pairs (1-based ids)")
        pairs = []
        for e in raw:
            if (
                not isinstance(e, list)
                or len(e) != 2
                or not all(isinstance(x, int) and not isinstance(x, bool) for x in e)
            ):
                raise gt.error("edges", f"expected [i, j] pairs of vehicle ids, got {e!r}")
            if not all(1 <= x <= n for x in e) or e[0] == e[1]:
                raise gt.error("edges", f"edge {e} must join two different ids in 1..{n}")
            pairs.append((int(e[0]), int(e[1])))
        edges = tuple(pairs)
        directed = gt.bool("directed", True)
    elif gt.has("edges") or gt.has("directed"):
        bad = "edges" if gt.has("edges") else "directed"
        raise gt.error(bad, f'only allowed with kind = "edges" (kind is {kind!r})')
    gt.done()
    graph_cfg = GraphConfig(kind, leader, edges, directed)

    ft = top.table("formation", {})
    shape = ft.str("shape", "triangle", SHAPES)
    size_m = ft.num("size_m", 1.0, positive=True)
    rotation_deg = ft.num("rotation_deg", 0.0)
    ft.done()
    formation_cfg = FormationConfig(shape, size_m, rotation_deg)

    lt = top.table("law", {})
    law_kind = lt.str("kind", "A", LAW_KINDS)
    autopilots = [v.autopilot for v in vehicles]
    base_a, base_b = profile_gains(autopilots)  # per autopilot profile
    inner = profile_inner(autopilots)
    tilt_deg = lt.num("tilt_max_deg", math.degrees(inner.tilt_max_rad), positive=True)
    if tilt_deg > TILT_MAX_DEG_LIMIT:
        raise lt.error("tilt_max_deg", f"{tilt_deg:g} deg is above {TILT_MAX_DEG_LIMIT:g} deg")
    inner = replace(inner, tilt_max_rad=math.radians(tilt_deg))
    ta, tb = lt.table("a", {}), lt.table("b", {})
    own_int = (ta.has("k_int"), tb.has("k_int"))  # else the profile's (or the default 0)
    a = _gains(ta, LawAGains, lambda g: g.validate(inner), base_a)
    b = _gains(tb, LawBGains, lambda g: g.validate(inner), base_b)
    lt.done()

    fence_t = top.table("fence", {})
    d = FenceConfig()
    fence = FenceConfig(
        fence_t.num("altitude_min_m", d.altitude_min_m, min_value=0.0),
        fence_t.num("altitude_max_m", d.altitude_max_m, positive=True),
        fence_t.num("radius_m", d.radius_m, positive=True),
    )
    if fence.altitude_max_m <= fence.altitude_min_m:
        raise fence_t.error(
            "altitude_max_m",
            f"must be above altitude_min_m ({fence.altitude_max_m:g} <= {fence.altitude_min_m:g})",
        )
    fence_t.done()
    if not fence.altitude_min_m <= altitude_m <= fence.altitude_max_m:
        raise top.error(
            "altitude_m",
            f"{altitude_m:g} m is outside the fence "
            f"[{fence.altitude_min_m:g}, {fence.altitude_max_m:g}] m",
        )

    frame = _parse_frame(top.table("frame", {}))

    zenoh_path: Path | None = None
    if top.has("zenoh"):
        zt = top.table("zenoh")
        rel = zt.str("config")
        zenoh_path = (base_dir or Path(".")) / rel
        if not zenoh_path.is_file():
            raise zt.error("config", f"no such file: {zenoh_path}")
        zt.done()
    top.done()

    swarm = SwarmConfig(
        path=path,
        name=name,
        altitude_m=altitude_m,
        rate_hz=rate_hz,
        graph=graph_cfg,
        formation=formation_cfg,
        law=LawConfig(law_kind, a, b, inner),
        vehicles=tuple(vehicles),
        zenoh_config=zenoh_path,
        gcs_system_id=gcs_sysid,
        fence=fence,
        frame=frame,
        time_base=time_base,
    )
    if (a.k_int > 0 and not own_int[0]) or (b.k_int > 0 and not own_int[1]):
        swarm = _profile_integral_on_graph(swarm, own_int)
    check_swarm(swarm)
    return swarm


def _profile_integral_on_graph(swarm: SwarmConfig, own_int: tuple[bool, bool]) -> SwarmConfig:
    """The profile's integral action only where it keeps the margins on the swarm's own graph
    (it was chosen on the paper's triangle; a long directed cycle's slow modes, ``|mu| << 1``,
    cannot take a zero at ``-k_int`` above their crossover): a law whose profile ``k_int`` fails
    :func:`coordinator.law.margins.check_laws` while its ``k_int = 0`` passes flies without it. A
    ``k_int`` the file sets itself is checked as written (refused in one line if it fails)."""
    from coordinator.law.margins import check_laws

    try:
        g = swarm.build_graph(None)
    except FormupError:
        return swarm  # check_swarm names the graph's error
    autopilots = [v.autopilot for v in swarm.vehicles]
    law = swarm.law
    a, b = law.a, law.b
    k3 = law.inner.k_angle

    def passes(la: LawAGains, lb: LawBGains) -> bool:
        try:
            check_laws(la, lb, k3, g, autopilots)
        except GainError:
            return False
        return True

    a0, b0 = replace(a, k_int=0.0), replace(b, k_int=0.0)
    if a.k_int > 0 and not own_int[0] and not passes(a, b0) and passes(a0, b0):
        a = a0
    if b.k_int > 0 and not own_int[1] and not passes(a0, b) and passes(a0, b0):
        b = b0
    return replace(swarm, law=replace(law, a=a, b=b))


def _parse_frame(t: Table) -> FrameConfig:
    """The ``[frame]`` table (see the module docstring)."""
    from coordinator.law import geodesy

    d = FrameConfig()
    kind = t.str("kind", d.kind, geodesy.FRAME_KINDS)
    origin = None
    if t.has("origin"):
        origin = t.vec("origin", 3)
        lat, lon, _ = origin
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise t.error("origin", f"lat {lat:g} / lon {lon:g} out of range (degrees)")
        if kind == "shared_local":
            raise t.error("origin", "a shared_local frame has no geodetic origin")
    vertical = t.str("vertical", d.vertical, geodesy.VERTICAL_MODES)
    max_off = t.num("max_origin_offset_m", d.max_origin_offset_m, positive=True)
    t.done()
    return FrameConfig(kind, origin, vertical, max_off)  # type: ignore[arg-type]


def check_swarm(swarm: SwarmConfig, graph_kind: str | None = None) -> None:
    """Build the graph, formation and law once; their errors become ConfigErrors."""
    from coordinator.law.law_b import check_law_b_stability
    from coordinator.law.margins import check_laws

    try:
        g = swarm.build_graph(graph_kind)
    except FormupError as exc:
        raise ConfigError(swarm.path, "graph", str(exc)) from None
    try:
        swarm.build_formation()
    except FormupError as exc:
        raise ConfigError(swarm.path, "formation", str(exc)) from None
    try:
        w = g.centroid_weights()
        if swarm.law.kind == "B":
            check_law_b_stability(g, swarm.law.b)
    except FormupError as exc:
        raise ConfigError(swarm.path, "graph", str(exc)) from None
    del w
    try:
        swarm.law.a.validate(swarm.law.inner, laplacian_eigs=np.linalg.eigvals(g.laplacian()))
    except GainError as exc:
        raise ConfigError(swarm.path, f"law.a.{exc.gain}", exc.reason) from None
    try:  # condition (8) extended with each autopilot's inner-loop lag (law.margins)
        autopilots = [v.autopilot for v in swarm.vehicles]
        check_laws(swarm.law.a, swarm.law.b, swarm.law.inner.k_angle, g, autopilots)
    except GainError as exc:
        raise ConfigError(swarm.path, f"law.{exc.gain}", exc.reason) from None


def load_swarm(path: str | Path) -> SwarmConfig:
    """Read and validate a swarm file."""
    p = Path(path)
    return parse_swarm(read_toml(p), str(p), p.parent)

"""Stateful: the road, learned from the flight itself, and which tracks are its traffic.

A drone's view holds more than the road: roofs, rooftop units, planters, parked cars, people on
the pavement. A detector finds some of them, the tracker follows them, and where they enter the
statistics a standing rooftop unit is a vehicle in a jam. This step learns the carriageway from
where traffic actually drives, and keeps out of the statistics what is not on it:

* **Learning.** For the first ``learn_s`` seconds of log time every track is held back (a
  latency, bounded: the tracks in view times the frames of that time). A track *drives* while
  its last ``teach_window_s`` (2 s) made ``teach_m`` (6 m) of net progress along a path at least
  ``straightness`` (0.8) straight, in steps none of which is half of it (a jump from one clutter
  box to the next is straight), measured (not coasting) now and in 80% of the window; it has
  *moved* once it drove. Only samples that drive at ``teach_kmh`` or faster teach: standing
  clutter never does, nor a pedestrian on the pavement, nor a track that hops between clutter
  boxes (it zig-zags) or coasts on its prediction (straight by construction); a queue stands on
  cells the traffic before it taught.
* **The road axis** (``road_angle_deg``, or inferred): the speed-weighted mean of the moving
  samples' velocity directions as axial data (angles doubled, so that both directions of a road
  agree). The axis is given in (-90, 90] degrees from the ground frame's x axis; direction +1 is
  the one with a positive component along it. A **centreline** ``across = c(along)`` (a
  polynomial of degree ``centreline_degree``, least squares on the moving samples) follows a
  gently curved road; lanes and the carriageway are measured across it.
* **A junction's roads** (:func:`_new_roads`): where the moving samples' headings, as axes, have
  more than one peak at least ``min_road_sep_deg`` (40) apart, each driven ``min_road_m`` (15 m)
  along by ``min_road_tracks`` (5) tracks (a turn's arc, a lane change, a curve or a pedestrian
  does not make one), each peak is a road of its own: its axis (the axial mean of the samples
  within half ``min_road_sep_deg`` of it), centreline, lanes and carriageway grid. The first (the
  highest peak) is the run's road axis, ``along_m``, ``direction`` and ``lane`` are measured on
  it; the others are ``run.json``'s ``road.roads``. A road whose traffic is too thin while
  learning (a cross street at red) is found later: the teaching samples along no road's axis are
  kept (the newest 20,000) and looked at once a second; and where they are over a tenth of the
  learning samples the first road's axis is learned from its own samples only. Each teaching
  sample teaches the road whose axis its heading is nearest; a point is on the carriageway where
  it is on any road's, turning tracks included; a junction's roads, whose lanes come from a few
  vehicles each, are not cut to their lanes' band (below). One road (a highway, an urban street):
  exactly the one-axis step, as before.
* **Lanes**, per direction: the peaks of the histogram of the moving samples' offsets from the
  centreline (``lane_bin_m`` bins, each track weighing one, peaks at least ``min_lane_gap_m``
  apart and driven by ``min_lane_tracks`` tracks); lane 1 is the rightmost in the direction of
  travel, lane n the n-th of that direction's lanes and never more than it has; a sample
  farther than ``max_lane_offset_m`` from every centre of its direction has lane 0, "on no known
  lane" (between lanes while changing, on the shoulder, before any lane was learned). Frozen once
  learned, so a lane number means one thing all flight. A direction too few of whose vehicles
  moved while learning (a red light) gets its lanes later, from its samples along the axis, once
  it has ``min_lane_samples`` of them (:meth:`Logic._lanes_later`); a lane first driven after the
  road was learned, beside its lanes, widens the carriageway's lanes' band (below) without a lane
  number (:meth:`Logic._band_later`).
* **The carriageway**: a grid (``grid_m`` cells) in road coordinates counting the samples of
  moving tracks, in two layers: motion along the axis, and motion across it (side streets). A
  layer is widened by ``margin_m`` across its motion and ``reach_m`` along it, so a lane seen
  in one stretch is carriageway down the view while a parked car 3 m beside the kerb lane is
  not. The grid keeps learning all flight. Or the user gives it: ``carriageway_m`` (a polygon
  in the run's ground frame, metres), ``carriageway_px`` (in the reference frame's pixels) or
  ``carriageway_geojson`` (a file holding a GeoJSON Polygon in WGS84, placed in the ground frame
  through the run's anchor, :mod:`schemas.geo`; an error when the run has no GPS anchor).
* **Direction** (+1 along the axis' way): a track's net displacement along the axis once it
  reaches ``direction_min_m`` (stable through stop-and-go); before that, the direction of the
  lanes its offset lies in (a vehicle standing in a queue since it came into view), else the
  sign of its velocity along the axis.
* **Left out**: a sample off the carriageway (reason ``off_carriageway``) goes on in the track
  outputs, marked, but never into the samples for counts, densities, Edie windows or the FD.
  A vehicle standing in a queue on the road stays in (it is on the carriageway); a parked car
  off it, a rooftop unit or a pedestrian on the pavement does not. A standing track that a
  moving one drives *through* (centres within ``pass_m``: a sign gantry, a road marking, a
  shadow) is not a vehicle either (reason ``passed_through``): from the first frame that shows
  it, its samples held ``decide_s`` seconds so that its first ones are decided too; the spot it
  stood on stays clutter for ``spot_s`` (a crossing's stripes are found anew after every
  signal cycle; a vehicle waiting there loses its standing time, not its count), and so does
  the spot where a track left out as ``intermittent`` stood. A standing
  track found in fewer than ``min_measured`` of its frames so far (``decide_s`` ahead) is
  a flicker of the detector on a shadow or a marking, not a vehicle waiting (reason
  ``intermittent``); a track that got 5 m away from where it was first seen at 10 km/h on
  average is a vehicle, and may coast as long as the tracker lets it (a tree, a dark car). A
  track seen for less than ``min_track_s`` in all (a tracker's fragment: a box on a gantry, a
  vehicle's rear found alone) is left out too (reason ``brief``): the ``decide_s`` latency knows;
  so is a track shorter than ``decide_s`` in all that never drove, was found in fewer than
  ``confirm_measured`` of its frames and never got ``confirm_m`` from where it was first seen
  (reason ``unconfirmed``: a fragment of a broken track, a flicker on a crossing's stripes; a
  vehicle seen briefly but throughout, or crossing the view, stays in). A track
  that has not driven keeps the first reason it was left out for (a thing on the pavement that
  a coast carries onto the carriageway, stripes found again), unless it got away from where it
  was first seen (5 m at 10 km/h on average: a vehicle under trees, measured too seldom to
  "drive"); it is released once it drives.
  A box no vehicle fills (wider across the road than ``max_width_m`` or longer than
  ``max_length_m``, measured where the road runs within 15 degrees of an image axis, so that the
  axis-aligned box is the footprint; on a diagonal road a box larger than the axis-aligned box
  of the largest vehicle) is a crossing's stripes or a group of things (reason ``oversize``); a
  track moving along the other image axis (a cross street at a junction) is measured along its own
  travel.
* **The stretch**: unless ``[run] x_range_m`` is given, Edie's windows and the count lines cover
  the interval of road along which the whole carriageway is inside the reference view, less
  ``edge_margin_m`` at each end (where tracks are still being confirmed). Sent downstream as a
  :class:`~schemas.messages.RoadModel` before the first samples.

Where no road can be learned (fewer than ``min_moving_tracks`` moving tracks by ``max_learn_s``),
the axis is the configured one (0 by default), there are no lanes, nothing is left out, and
``RoadModel.learned`` says so.

State: the held-back tracks while learning, the learning samples, per track its first position
and direction evidence (evicted ``evict_s`` after it was last seen), the grid. All bounded by
the view and the learning time, never by the length of the flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from harpy.schemas.messages import RoadModel, Tracks, VehicleSamples
from harpy.streams.errors import BadInput
from harpy.streams.validate import Limit, checked

REASONS = ("", "off_carriageway", "passed_through", "intermittent", "brief", "oversize", "unconfirmed")  # Tracks.road: index into REASONS; 0 = in the statistics
OFF_CARRIAGEWAY, PASSED_THROUGH, INTERMITTENT, BRIEF, OVERSIZE, UNCONFIRMED = 1, 2, 3, 4, 5, 6
STANDING_KMH, PASSING_KMH = 5.0, 8.0  # a standing track, and a track that drives through it
MAX_GRID_CELLS = 4_000_000  # carriageway grid cells (2 km x 2 km at 1 m): bounds the memory whatever the view
_POLY = Limit(-1e6, 1e6, kind="points", optional=True, unit="m")


@checked({
    "road_angle_deg": Limit(-360, 360, optional=True, unit="deg", what="road axis from the ground x axis; none: inferred"),
    "learn_s": Limit(0, 600, unit="s", what="log time held back while the road is learned"),
    "max_learn_s": Limit(0, 600, unit="s", what="longest learning, when too few tracks move"),
    "min_moving_tracks": Limit(1, 10_000, kind="int"),
    "teach_kmh": Limit(0, 300, unit="km/h", what="least speed of a sample that teaches the carriageway"),
    "teach_window_s": Limit(0.1, 60, unit="s"), "teach_m": Limit(0, 1000, unit="m"), "straightness": Limit(0, 1),
    "centreline_degree": Limit(0, 3, kind="int"),
    "grid_m": Limit(0.1, 20, unit="m"), "margin_m": Limit(0, 50, unit="m"), "reach_m": Limit(0, 1000, unit="m"),
    "min_samples": Limit(1, 1_000_000, kind="int", what="passes of tracks along the axis that make a cell carriageway"),
    "min_cross_passes": Limit(1, 1_000_000, kind="int", what="passes across the axis (side streets) that do"),
    "exclude_off_road": Limit(kind="bool"),
    "pass_m": Limit(0, 20, unit="m", what="a moving track's centre this close to a standing one drives through it; 0: off"),
    "decide_s": Limit(0, 60, unit="s", what="latency that lets a pass-through decide a standing track's first samples"),
    "spot_s": Limit(0, 3600, unit="s", what="how long a spot that traffic drove through stays clutter"),
    "min_measured": Limit(0, 1, what="share of its frames a standing track must be detected in; 0: off"),
    "min_track_s": Limit(0, 60, unit="s", what="shortest track that enters the statistics (at most decide_s); 0: off"),
    "confirm_measured": Limit(0, 1, what="share of its frames a track shorter than decide_s that never drove must be "
                              "detected in; 0: off"),
    "confirm_m": Limit(0, 1000, unit="m", what="distance from where it was first seen that confirms such a track"),
    "max_width_m": Limit(0, 100, lo_open=True, unit="m", what="widest box across the road a vehicle fills"),
    "max_length_m": Limit(0, 200, lo_open=True, unit="m", what="longest box along the road a vehicle fills"),
    "carriageway_m": _POLY, "carriageway_px": replace(_POLY, unit="px"),
    "carriageway_geojson": Limit(kind="str", optional=True, what="a GeoJSON file holding the carriageway's Polygon"),
    "carriageway_lonlat": replace(_POLY, lo=-180, hi=180, unit="deg"),
    "direction_min_m": Limit(0, 1000, unit="m"),
    "lane_bin_m": Limit(0.01, 10, unit="m"), "min_lane_gap_m": Limit(0, 50, lo_open=True, unit="m"),
    "max_lane_offset_m": Limit(0, 50, lo_open=True, unit="m"), "min_lane_samples": Limit(1, 1_000_000, kind="int"),
    "min_lane_tracks": Limit(1, 10_000, kind="int", what="tracks that must drive a lane for it to be one"),
    "edge_margin_m": Limit(0, 1000, unit="m"), "evict_s": Limit(0, 600, lo_open=True, unit="s"),
    "min_road_tracks": Limit(1, 10_000, kind="int", what="tracks that must drive along another heading for it to be a "
                             "road of its own (a junction's cross street)"),
    "min_road_sep_deg": Limit(10, 90, unit="deg", what="least angle between two roads' axes"),
    "min_road_m": Limit(0, 1000, unit="m", what="how far along a new road's heading a track must drive to count for it"),
}, relations=(
    (lambda c: c.max_learn_s >= c.learn_s, lambda c: f"max_learn_s = {c.max_learn_s!r}: under learn_s {c.learn_s!r}; "
     "give max_learn_s >= learn_s"),
    (lambda c: c.min_track_s <= c.decide_s, lambda c: f"min_track_s = {c.min_track_s!r}: over decide_s {c.decide_s!r} "
     "(a track's length is known decide_s after each frame); give min_track_s <= decide_s"),
    (lambda c: c.decide_s < c.evict_s, lambda c: f"decide_s = {c.decide_s!r}: not under evict_s {c.evict_s!r} (a "
     "held frame's tracks must still be known when it is decided); give decide_s < evict_s"),
    (lambda c: sum(p is not None for p in (c.carriageway_m, c.carriageway_px, c.carriageway_lonlat)) <= 1,
     lambda c: "more than one of carriageway_m, carriageway_px and carriageway_geojson given; give one polygon"),
    (lambda c: all(p is None or len(p) >= 3 for p in (c.carriageway_m, c.carriageway_px)),
     lambda c: f"{'carriageway_m' if c.carriageway_m is not None else 'carriageway_px'}: fewer than 3 points; "
               "give at least 3 [x, y] corners"),
))
@dataclass(frozen=True)
class Config:
    """The ``[road]`` section: how the carriageway, axis and lanes are learned (module docstring)."""

    road_angle_deg: float | None = None
    learn_s: float = 20.0
    max_learn_s: float = 90.0
    min_moving_tracks: int = 5
    teach_kmh: float = 10.0
    teach_window_s: float = 2.0
    teach_m: float = 6.0
    straightness: float = 0.8
    centreline_degree: int = 2
    grid_m: float = 1.0
    margin_m: float = 1.0
    reach_m: float = 40.0
    min_samples: int = 2
    min_cross_passes: int = 3
    exclude_off_road: bool = True
    pass_m: float = 1.5
    decide_s: float = 4.0
    spot_s: float = 120.0
    min_measured: float = 0.5
    min_track_s: float = 1.0
    confirm_measured: float = 0.8
    confirm_m: float = 15.0
    max_width_m: float = 6.0
    max_length_m: float = 25.0
    carriageway_m: tuple | None = None
    carriageway_px: tuple | None = None
    carriageway_geojson: str | None = None  # the file the polygon below was read from (harpy.pipeline.load_config)
    carriageway_lonlat: tuple | None = None  # the carriageway in WGS84 (lon, lat), placed through the run's anchor
    direction_min_m: float = 3.0
    lane_bin_m: float = 0.25
    min_lane_gap_m: float = 2.6
    max_lane_offset_m: float = 1.6
    min_lane_samples: int = 200
    min_lane_tracks: int = 3
    edge_margin_m: float = 15.0
    evict_s: float = 5.0
    min_road_tracks: int = 5
    min_road_sep_deg: float = 40.0
    min_road_m: float = 15.0

    def build(self, state: "State | None") -> "Logic":
        return Logic(self, state or State())


@dataclass
class Model:
    """What was learned: the axis, centreline, lanes, grid and stretch (plain data, for run.json)."""

    learned: bool
    why: str
    angle_deg: float
    angle_source: str                 # "config" or "inferred"
    centreline: list[float]           # polynomial coefficients, highest power first (np.polyval)
    lanes: dict[int, list[float]]     # direction -> lane centres (offset from the centreline, m), lane 1 first
    x_range_m: list[float] | None     # the stretch the whole carriageway is seen along
    moving_tracks: int
    carriageway: str                  # "learned", "given (m)", "given (px)" or "none"
    grid_origin: list[float]          # (along, across) of cell (0, 0), m
    grid_shape: list[int]
    note: str = ""                    # what the run should know about what was learned


@dataclass
class Road:
    """Another road of a junction than the first (:class:`Model`'s): its axis, centreline, lanes and grid."""

    angle_deg: float
    centreline: list[float]
    lanes: dict[int, list[float]]
    grid_origin: list[float]
    grid_shape: list[int]
    tracks: int                       # the tracks it was learned from
    t_ns: int                         # log time it was learned at


@dataclass
class State:
    t_first: int | None = None
    pending: list = field(default_factory=list)        # held-back Tracks while learning
    learn: list = field(default_factory=list)          # per frame: (x, y, vx, vy, id, t_ns) of the samples that teach
    moving_ids: list = field(default_factory=list)     # tracks that moved while learning (sorted)
    # track id -> [x0, y0, last_seen_ns, drove 0/1, [[t_ns, x, y, measured]] over teach_window_s, frames,
    #              frames measured, first_seen_ns, got away at 10 km/h 0/1, the reason it was first left out
    #              for while it had not driven (0: none; see _emit)] (see _movement)
    first: dict = field(default_factory=dict)
    model: Model | None = None
    grid: np.ndarray | None = None                     # (2 layers, along cells, across cells) sample counts
    taught: dict = field(default_factory=dict)         # track id -> [x, y, t_ns, grid cell] of its last taught sample
    through: dict = field(default_factory=dict)        # standing track id -> 1 once a moving track drove through it
    spots: list = field(default_factory=list)          # [x, y, t_ns, track id]: where traffic drove through a standing track, or a flicker stood
    delay: list = field(default_factory=list)          # (Tracks, drives or None: held while learning) waiting out decide_s
    reference: list | None = None                      # ground rectangle of the reference view (x0, x1, y0, y1)
    roads: list = field(default_factory=list)          # the junction's other roads (Road), in the order learned
    grids: list = field(default_factory=list)          # their grids, as ``grid``
    cand: list = field(default_factory=list)           # teaching samples along no road's axis yet (bounded), as ``learn``
    next_road_ns: int = 0                              # when the candidates are next looked at for a road (each 1 s)
    lane_cand: dict = field(default_factory=dict)      # "road index +/-" -> [offset, id] rows of a direction with no lanes yet
    band_cand: list = field(default_factory=list)      # one road: [offset, id, direction] rows of its newest teaching samples along it
    band_lanes: list = field(default_factory=list)     # one road: lanes driven since it was learned, beside its lanes (the band only)
    next_band_ns: int = 0                              # when band_cand is next looked at (each 1 s)


def _axial_angle(vx: np.ndarray, vy: np.ndarray) -> float:
    """The mean axis of velocity vectors, degrees in (-90, 90]: angles doubled, weighted by speed."""
    phi = np.arctan2(vy, vx)
    w = np.hypot(vx, vy)
    a = 0.5 * math.degrees(math.atan2(float(np.sum(w * np.sin(2 * phi))), float(np.sum(w * np.cos(2 * phi)))))
    return 90.0 if a <= -90.0 else a


def _axial_gap(a, b) -> np.ndarray:
    """The angle between axes ``a`` and ``b`` (degrees; an axis and its reverse are one), in [0, 90]."""
    d = np.abs(np.asarray(a, float) - b) % 180.0
    return np.minimum(d, 180.0 - d)


def _new_roads(s: np.ndarray, axes: list[float], cfg: "Config") -> list[tuple[float, np.ndarray]]:
    """The roads the teaching samples ``s`` (rows x, y, vx, vy, id, t) show besides those along
    ``axes``: peaks of the histogram of the samples' headings as axes (1 degree bins, each track
    weighing one, smoothed by a Gaussian of 3 degrees), at least ``min_road_sep_deg`` from every
    axis and from each other, along which (within half that) ``min_road_tracks`` tracks drove
    ``min_road_m`` (a turn's arc, a lane change or a tracker's wobble does not). Per road found,
    highest peak first: its peak (degrees in [0, 180)) and the mask of the samples within half of
    ``min_road_sep_deg`` of it."""
    if len(s) == 0:
        return []
    head = np.degrees(np.arctan2(s[:, 3], s[:, 2])) % 180.0
    half = cfg.min_road_sep_deg / 2
    free = np.ones(len(s), bool)
    for a in axes:
        free &= _axial_gap(head, a) > half
    if not free.any():
        return []
    _, inv, per = np.unique(s[:, 4], return_inverse=True, return_counts=True)
    if len(np.unique(inv[free])) < cfg.min_road_tracks:
        return []
    hist = np.bincount(np.floor(head[free]).astype(int) % 180, weights=1.0 / per[inv][free], minlength=180)
    k = np.arange(-9, 10)
    smooth = np.zeros(180)
    for dk, w in zip(k.tolist(), np.exp(-0.5 * (k / 3.0) ** 2).tolist()):
        smooth += w * np.roll(hist, dk)
    peak = (smooth > 0) & (smooth >= np.roll(smooth, 1)) & (smooth >= np.roll(smooth, -1))
    found: list[tuple[float, np.ndarray]] = []
    for i in sorted(np.flatnonzero(peak).tolist(), key=lambda i: (-smooth[i], i)):
        c = i + 0.5
        if (_axial_gap(c, np.array(list(axes) + [f[0] for f in found] + [1e9]))[:-1] < cfg.min_road_sep_deg).any():
            continue
        near = free & (_axial_gap(head, c) <= half)
        if (_spans(s[near], c) >= cfg.min_road_m).sum() >= cfg.min_road_tracks:
            found.append((c, near))
    return found


def _spans(s: np.ndarray, axis_deg: float) -> np.ndarray:
    """Per track of the samples ``s`` (rows x, y, vx, vy, id, t): how far along ``axis_deg`` its samples reach, m."""
    if not len(s):
        return np.zeros(0)
    a = math.radians(axis_deg)
    u = s[:, 0] * math.cos(a) + s[:, 1] * math.sin(a)
    _, inv = np.unique(s[:, 4], return_inverse=True)
    hi = np.full(inv.max() + 1, -np.inf)
    lo = np.full(inv.max() + 1, np.inf)
    np.maximum.at(hi, inv, u)
    np.minimum.at(lo, inv, u)
    return hi - lo


def _centreline(along: np.ndarray, across: np.ndarray, ids: np.ndarray, degree: int) -> list[float]:
    """The centreline's shape ``across = sum_k b_k along^k`` (k = 1..degree, no constant: lanes are
    measured from the axis through the origin), by least squares *within* tracks: each track's
    own mean is taken out, so that how many vehicles drive in which lane where (a queue in one
    direction, an empty lane) cannot bend it; only how the tracks themselves curve does.
    Coefficients highest power first (``np.polyval``), the constant 0."""
    if degree == 0 or len(along) < 10:
        return [0.0]
    scale = max(1.0, float(np.max(np.abs(along))))
    u = along / scale
    X = np.stack([u ** k for k in range(1, degree + 1)], 1)
    _, inv = np.unique(ids, return_inverse=True)
    n = np.bincount(inv).astype(float)
    Xd = X - (np.stack([np.bincount(inv, X[:, k]) for k in range(degree)], 1) / n[:, None])[inv]
    yd = across - (np.bincount(inv, across) / n)[inv]
    if np.linalg.matrix_rank(Xd) < degree:
        return [0.0]
    b = np.linalg.lstsq(Xd, yd, rcond=None)[0] / scale ** np.arange(1, degree + 1)
    return [float(v) for v in b[::-1]] + [0.0]


def near_image_axis(angle_deg: float, within_deg: float = 15.0) -> bool:
    """Does a road at ``angle_deg`` run within ``within_deg`` of the image's x or y axis (so that an
    axis-aligned box is a vehicle's footprint)?

    >>> near_image_axis(-3.0), near_image_axis(95.0), near_image_axis(35.0)
    (True, True, False)
    """
    a = angle_deg % 90.0
    return min(a, 90.0 - a) <= within_deg


def box_dims(ex: np.ndarray, ey: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Length along the road and width across it (m) of vehicles whose axis-aligned ground boxes
    have extents ``ex``, ``ey``: a L x W rectangle at the road's angle a has the box
    ``ex = L|cos a| + W|sin a|``, ``ey = L|sin a| + W|cos a|``, solved where the road runs within 30
    degrees of an image axis (``|cos 2a| >= 0.5``; nearer 45 degrees the box cannot tell length
    from width); NaN there and where the solution is not positive.

    >>> [round(float(v[0]), 2) for v in box_dims(np.array([4.5]), np.array([1.8]), 0.0)]
    [4.5, 1.8]
    >>> [round(float(v[0]), 2) for v in box_dims(np.array([1.8]), np.array([4.5]), 90.0)]
    [4.5, 1.8]
    """
    a = math.radians(angle_deg)
    c, s = abs(math.cos(a)), abs(math.sin(a))
    det = c * c - s * s
    if abs(det) < 0.5:
        nan = np.full(len(ex), np.nan)
        return nan, nan.copy()
    length = (ex * c - ey * s) / det
    width = (ey * c - ex * s) / det
    bad = ~((length > 0) & (width > 0))
    return np.where(bad, np.nan, length), np.where(bad, np.nan, width)


def road_coords(x: np.ndarray, y: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground (x, y) to (along the axis, across it), m."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return x * c + y * s, -x * s + y * c


def inside(poly: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Points inside a polygon (even-odd rule), vectorised over the points.

    >>> inside(np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float), np.array([1.0, 3.0]), np.array([1.0, 1.0])).tolist()
    [True, False]
    """
    res = np.zeros(len(x), bool)
    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    for ax, ay, bx, by in zip(px, py, qx, qy):
        crosses = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = ax + (y - ay) * (bx - ax) / (by - ay)
        res ^= crosses & (x < xc)
    return res


class Logic:
    def __init__(self, cfg: Config, st: State):
        self.cfg, self.st = cfg, st
        self._mask: dict = {}  # per road the widened grid, recomputed when its grid learns a cell
        self._poly = None

    def snapshot(self) -> State:
        import copy

        return copy.deepcopy(self.st)

    # -- the stream ----------------------------------------------------------------------------
    def on_item(self, tr: Tracks) -> list:
        cfg, st = self.cfg, self.st
        t = tr.ctx.t_ns
        if st.t_first is None:
            st.t_first = t
            st.reference = self._view(tr.ctx)
        if cfg.carriageway_lonlat is not None and self._poly is None:
            self._poly = self._placed(tr.ctx)
        moved, drives = self._movement(tr)
        self._passing(tr, moved, drives)
        if st.model is not None:
            st.delay.append((tr, drives))
            return self._release(t)
        st.pending.append(tr)
        m = drives & moved & (tr.speed_kmh >= cfg.teach_kmh) if len(tr) else np.zeros(0, bool)
        if m.any():
            st.learn.append(np.stack([tr.x_m[m], tr.y_m[m], tr.vx_mps[m], tr.vy_mps[m], tr.id[m].astype(float),
                                      np.full(int(m.sum()), float(t))], 1))
            st.moving_ids = sorted(set(st.moving_ids) | set(tr.id[m].tolist()))
        age = (t - st.t_first) / 1e9
        enough = len(st.moving_ids) >= cfg.min_moving_tracks
        if (age >= cfg.learn_s and enough) or age >= cfg.max_learn_s:
            return self._learn()
        return []

    def on_eof(self) -> list:
        out = self._learn() if self.st.model is None and self.st.t_first is not None else []
        return out + self._release(None)

    def _release(self, now: int | None) -> list:
        """The held frames that waited out ``decide_s`` (all of them at the end: ``now`` None)."""
        st, out = self.st, []
        lag = int(round(self.cfg.decide_s * 1e9))
        while st.delay and (now is None or st.delay[0][0].ctx.t_ns <= now - lag):
            out += self._emit(*st.delay.pop(0))
        return out

    def _passing(self, tr: Tracks, moved: np.ndarray, drives: np.ndarray) -> None:
        """Standing tracks that a moving track of the same frame drives through are marked (for good):
        its centre within ``pass_m`` of theirs, or inside the middle of their box (its central 80%
        on the ground: a crossing's stripes, found as one large box, are driven over off centre).
        The box test only where the road runs within 15 degrees of an image axis: on a diagonal
        road an axis-aligned box is no footprint (a truck's covers the lane beside it)."""
        if not self.cfg.pass_m or len(tr) < 2:
            return
        standing = ~moved & (tr.speed_kmh < STANDING_KMH)
        fast = moved & (tr.speed_kmh >= PASSING_KMH)  # a vehicle that drove, moving now (departing a stop line too)
        if not standing.any() or not fast.any():
            return
        sx, sy, fx, fy = tr.x_m[standing], tr.y_m[standing], tr.x_m[fast], tr.y_m[fast]
        hit = np.hypot(sx[:, None] - fx[None], sy[:, None] - fy[None]) <= self.cfg.pass_m
        m = self.st.model
        if m is None or not near_image_axis(m.angle_deg):
            self._mark(tr, standing, hit.any(1))
            return
        box = tr.xyxy[standing]
        corners = tr.ctx.to_ground(np.concatenate([box[:, :2], box[:, 2:]]))
        half = 0.4 * np.abs(corners[len(box):] - corners[:len(box)])  # 80% of the box's ground extent, halved
        hit |= (np.abs(fx[None] - sx[:, None]) <= half[:, :1]) & (np.abs(fy[None] - sy[:, None]) <= half[:, 1:])
        self._mark(tr, standing, hit.any(1))

    def _mark(self, tr: Tracks, standing: np.ndarray, hit: np.ndarray) -> None:
        """The standing tracks driven through, and the spot each stood on (remembered ``spot_s``):
        a standing track found there later is the same clutter found again (a crossing's stripes
        are found anew after every cycle), unless it drives off."""
        st, t = self.st, tr.ctx.t_ns
        ids, xs, ys = tr.id[standing], tr.x_m[standing], tr.y_m[standing]
        for vid, x, y in zip(ids[hit].tolist(), xs[hit].tolist(), ys[hit].tolist()):
            st.through[vid] = 1
            st.spots.append([x, y, t, vid])
        keep = int(round(self.cfg.spot_s * 1e9))
        st.spots = [p for p in st.spots if t - p[2] <= keep][-1000:]  # bounded: the newest thousand
        if st.spots and (~hit).any():
            sp = np.array(st.spots)
            d = np.hypot(xs[~hit, None] - sp[None, :, 0], ys[~hit, None] - sp[None, :, 1])
            near = (d <= self.cfg.pass_m) & (ids[~hit, None] != sp[None, :, 3])  # another track's spot
            for vid in ids[~hit][near.any(1)].tolist():
                st.through[vid] = 1

    def _movement(self, tr: Tracks) -> tuple[np.ndarray, np.ndarray]:
        """Per track of the frame: does it drive now (over the last ``teach_window_s`` at least
        ``teach_m`` of net progress, at least ``straightness`` of the path it took: a tracker
        hopping between clutter boxes zig-zags, its net progress a small part of its path), and
        has it ever (moved)?"""
        st, t, cfg = self.st, tr.ctx.t_ns, self.cfg
        out = np.zeros(len(tr), bool)
        drives = np.zeros(len(tr), bool)
        span = int(round(cfg.teach_window_s * 1e9))
        for i, (vid, x, y, meas) in enumerate(zip(tr.id.tolist(), tr.x_m.tolist(), tr.y_m.tolist(), tr.measured.tolist())):
            f = st.first.get(vid)
            if f is None:
                f = st.first[vid] = [x, y, t, 0, [], 0, 0, t, 0, 0]
            f[2] = t
            f[5] += 1
            f[6] += int(meas)
            if not f[8] and t > f[7]:  # away from where it was first seen at 10 km/h on average: a vehicle, found or not
                d = math.hypot(x - f[0], y - f[1])
                f[8] = int(d >= 5.0 and d / ((t - f[7]) / 1e9) >= 10 / 3.6)
            h = f[4]
            h.append([t, x, y, int(meas)])
            while h[0][0] < t - span:
                h.pop(0)
            # measured now and in most of the window: a track coasting on its prediction is straight by construction
            net = math.hypot(x - h[0][1], y - h[0][2])
            # (the cheap tests first: most tracks in view stand, and stop at the first)
            if net >= cfg.teach_m and meas and h[-1][0] - h[0][0] >= 0.8 * span and sum(e[3] for e in h) >= 0.8 * len(h):
                steps = [math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip(h, h[1:])]
                # and smooth: no one step is half the progress (a track jumping from one clutter box to the next)
                drives[i] = net >= cfg.straightness * sum(steps) and len(steps) >= 3 and max(steps) <= 0.5 * net
            if drives[i]:
                f[3] = 1
            out[i] = bool(f[3])
        if st.model is not None:  # while learning, the held-back frames still need every first position
            gone = [vid for vid, f in st.first.items() if t - f[2] > self.cfg.evict_s * 1e9]
            for vid in gone:
                del st.first[vid]
                st.taught.pop(vid, None)
                st.through.pop(vid, None)
        return out, drives

    # -- learning ------------------------------------------------------------------------------
    def _learn(self) -> list:
        cfg, st = self.cfg, self.st
        s = np.concatenate(st.learn) if st.learn else np.zeros((0, 6))
        n_moving = len(st.moving_ids)
        learned = n_moving >= cfg.min_moving_tracks
        why = "" if learned else (f"{n_moving} tracks drove {cfg.teach_m:g} m in {cfg.teach_window_s:g} s in the first "
                                  f"{cfg.max_learn_s:g} s (at least {cfg.min_moving_tracks} needed)")
        # a junction: more than one road in the traffic (headings min_road_sep_deg apart), each its own
        # axis, centreline and lanes; the first (the one most tracks drove) is the run's road axis
        roads = _new_roads(s, [], cfg) if learned and cfg.road_angle_deg is None else []
        # the first road's own samples: also where another road's traffic is too thin to be one yet, but
        # more than a tenth of the samples (a junction's cross street at red: it would skew the axis)
        own = roads[0][1] if len(roads) >= 2 or (len(roads) == 1 and roads[0][1].mean() < 0.9) else np.ones(len(s), bool)
        if cfg.road_angle_deg is not None:
            angle, source = float(cfg.road_angle_deg), "config"
        elif learned:
            angle, source = _axial_angle(s[own, 2], s[own, 3]), "inferred"
        else:
            angle, source = 0.0, "default"
        centre, lanes = self._shape(s[own], angle, learned)
        if cfg.carriageway_m is not None:
            kind = "given (m)"
        elif cfg.carriageway_px is not None:
            kind = "given (px)"
        elif cfg.carriageway_lonlat is not None:
            kind = "given (GeoJSON)"
        else:
            kind = "learned" if learned and cfg.exclude_off_road else "none"
        lo, shape = self._frame(angle)
        st.model = Model(learned=learned, why=why, angle_deg=angle, angle_source=source, centreline=centre,
                         lanes=lanes, x_range_m=None, moving_tracks=n_moving, carriageway=kind,
                         grid_origin=lo, grid_shape=shape)
        st.grid = np.zeros((2, shape[0], shape[1]), np.int32)
        t_learn = int(s[-1, 5]) if len(s) else (st.pending[-1].ctx.t_ns if st.pending else 0)
        for _, mask in roads[1:]:
            self._add_road(s[mask], t_learn, seed=False)
        if learned:
            self._teach(s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4].astype(np.int64), s[:, 5].astype(np.int64))
        st.model.x_range_m = self._stretch()
        st.learn, st.moving_ids = [], []
        pending, st.pending = st.pending, []
        t0 = pending[0].ctx.t_ns if pending else 0
        out: list = [RoadModel(t_ns=t0, angle_deg=angle, x_range_m=None if st.model.x_range_m is None else tuple(st.model.x_range_m),
                               lanes={d: tuple(c) for d, c in lanes.items()}, learned=learned)]
        st.delay += [(tr, None) for tr in pending]
        return out + self._release(pending[-1].ctx.t_ns if pending else None)

    def _shape(self, s: np.ndarray, angle: float, learned: bool) -> tuple[list[float], dict[int, list[float]]]:
        """A road's centreline and lanes (per direction, lane 1 first) from its teaching samples."""
        cfg = self.cfg
        along, across = road_coords(s[:, 0], s[:, 1], angle)
        va, _ = road_coords(s[:, 2], s[:, 3], angle)
        centre = _centreline(along, across, s[:, 4], cfg.centreline_degree) if learned else [0.0]
        off = across - np.polyval(centre, along)
        lanes: dict[int, list[float]] = {}
        if learned:
            for d in (1, -1):
                m = (np.sign(va) == d)
                if m.sum() >= cfg.min_lane_samples:
                    lanes[d] = self._peaks(off[m], s[m, 4], d)
        return centre, lanes

    def _frame(self, angle: float) -> tuple[list[float], list[int]]:
        """The grid of a road at ``angle``: the origin (along, across) of its cell (0, 0) and its shape,
        covering the reference view and ``reach_m`` + 20 m round it."""
        cfg = self.cfg
        x0, x1, y0, y1 = self.st.reference
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        ca, cc = road_coords(corners[:, 0], corners[:, 1], angle)
        pad = cfg.reach_m + 20.0
        lo = [float(np.floor((ca.min() - pad) / cfg.grid_m) * cfg.grid_m), float(np.floor((cc.min() - pad) / cfg.grid_m) * cfg.grid_m)]
        shape = [int(np.ceil((ca.max() - ca.min() + 2 * pad) / cfg.grid_m)), int(np.ceil((cc.max() - cc.min() + 2 * pad) / cfg.grid_m))]
        while shape[0] * shape[1] > MAX_GRID_CELLS:  # a huge view: coarser cells would be better, a clipped grid is bounded
            shape = [max(1, shape[0] // 2), max(1, shape[1] // 2)]
        return lo, shape

    def _geom(self, k: int):
        """Road ``k`` (0: the model's) and its grid."""
        st = self.st
        return (st.model, st.grid) if k == 0 else (st.roads[k - 1], st.grids[k - 1])

    def _axes(self) -> list[float]:
        return [self.st.model.angle_deg] + [r.angle_deg for r in self.st.roads]

    def _add_road(self, rows: np.ndarray, t_ns: int, seed: bool = True) -> None:
        """Another road, from the teaching samples along it: its axis, centreline, lanes and grid (the
        samples' passes counted in it where ``seed``; else :meth:`_teach` counts them)."""
        st = self.st
        angle = _axial_angle(rows[:, 2], rows[:, 3])
        centre, lanes = self._shape(rows, angle, True)
        lo, shape = self._frame(angle)
        st.roads.append(Road(angle_deg=angle, centreline=centre, lanes=lanes, grid_origin=lo, grid_shape=shape,
                             tracks=int(len(np.unique(rows[:, 4]))), t_ns=int(t_ns)))
        grid = np.zeros((2, shape[0], shape[1]), np.int32)
        st.grids.append(grid)
        k = len(st.roads)
        if seed:  # a pass: each track counts once in each cell
            g = st.roads[-1]
            along, across = road_coords(rows[:, 0], rows[:, 1], angle)
            va, vc = road_coords(rows[:, 2], rows[:, 3], angle)
            i, j, ok = self._cells(along, across - np.polyval(g.centreline, along), g)
            layer = (np.abs(vc) > np.abs(va)).astype(np.int64)
            key = np.unique(np.stack([rows[ok, 4].astype(np.int64), layer[ok], i[ok], j[ok]], 1), axis=0)
            np.add.at(grid, (key[:, 1], key[:, 2], key[:, 3]), 1)
        self._mask.pop(k, None)

    def _collect(self, x, y, vx, vy, ids, t) -> None:
        """Teaching samples along no road's axis (within half ``min_road_sep_deg``) kept as candidates
        for another road (the newest 20,000)."""
        head = np.degrees(np.arctan2(vy, vx)) % 180.0
        free = np.ones(len(x), bool)
        for a in self._axes():
            free &= _axial_gap(head, a) > self.cfg.min_road_sep_deg / 2
        if not free.any():
            return
        st = self.st
        st.cand.append(np.stack([x[free], y[free], vx[free], vy[free], ids[free].astype(float),
                                 np.broadcast_to(np.asarray(t, float), x.shape)[free]], 1))
        if sum(len(c) for c in st.cand) > 20_000:
            st.cand = [np.concatenate(st.cand)[-20_000:]]

    def _nearest(self, vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
        """Per velocity: the road whose axis its heading is nearest (0 where there is one road)."""
        if not self.st.roads:
            return np.zeros(len(vx), np.int64)
        head = np.degrees(np.arctan2(vy, vx)) % 180.0
        return np.argmin(np.stack([_axial_gap(head, a) for a in self._axes()]), axis=0)

    def _lanes_later(self, x, y, vx, vy, ids) -> None:
        """A direction of a road that had no lanes when the road was learned (too few of its vehicles
        moved then: a red light, a junction's road learned later): its lanes from its teaching
        samples once it has ``min_lane_samples`` of them and a lane ``min_lane_tracks`` tracks
        drove, frozen then like the others (the newest 5,000 samples kept meanwhile; only samples
        within half ``min_road_sep_deg`` of its axis: a turn or a cross street's vehicle is in no lane)."""
        st, cfg = self.st, self.cfg
        missing = [(k, d) for k in range(1 + len(st.roads)) for d in (1, -1) if not self._geom(k)[0].lanes.get(d)]
        if not missing or not len(x):
            return
        road = self._nearest(vx, vy)
        head = np.degrees(np.arctan2(vy, vx)) % 180.0
        for k, d in missing:
            g = self._geom(k)[0]
            sel = (road == k) & (_axial_gap(head, g.angle_deg) <= cfg.min_road_sep_deg / 2)  # along it, not turning
            along, across = road_coords(x[sel], y[sel], g.angle_deg)
            va, _ = road_coords(vx[sel], vy[sel], g.angle_deg)
            m = np.sign(va) == d
            if not m.any():
                continue
            key = f"{k}{'+' if d > 0 else '-'}"
            rows = np.concatenate(st.lane_cand.get(key, []) + [
                np.stack([across[m] - np.polyval(g.centreline, along[m]), ids[sel][m].astype(float)], 1)])[-5000:]
            lanes = self._peaks(rows[:, 0], rows[:, 1], d) if len(rows) >= cfg.min_lane_samples else []
            if lanes:
                g.lanes[d] = lanes
                st.lane_cand.pop(key, None)
                self._mask.pop(k, None)
            else:
                st.lane_cand[key] = [rows]

    def _band_later(self, x, y, vx, vy, ids, t: int) -> None:
        """One road: a lane driven after the road was learned (its lanes came from the vehicles of
        the first ``learn_s``: a lane that was empty or stood at red then) widens the lanes' band of
        :meth:`_carriageway`, where it lies beside the band (its centre within twice
        ``min_lane_gap_m`` of a lane's) and ``min_lane_tracks`` tracks drove it; its lane number stays
        0 (lanes are frozen). From the newest 5,000 teaching samples along the axis, looked at once a
        second. A junction's roads are not cut to a band: nothing to do there."""
        st, cfg = self.st, self.cfg
        m = st.model
        if st.roads or not m.lanes or not len(x):
            return
        head = np.degrees(np.arctan2(vy, vx)) % 180.0
        sel = _axial_gap(head, m.angle_deg) <= cfg.min_road_sep_deg / 2  # along it, not turning
        if sel.any():
            along, across = road_coords(x[sel], y[sel], m.angle_deg)
            va, _ = road_coords(vx[sel], vy[sel], m.angle_deg)
            rows = np.stack([across - np.polyval(m.centreline, along), ids[sel].astype(float), np.sign(va)], 1)
            st.band_cand = [np.concatenate(st.band_cand + [rows])[-5000:]]
        if t < st.next_band_ns or not st.band_cand:
            return
        st.next_band_ns = t + 1_000_000_000
        rows = st.band_cand[0]
        known = [c for cs in m.lanes.values() for c in cs]
        found = []
        for d in (1, -1):
            r = rows[rows[:, 2] == d]
            if len(r) >= cfg.min_lane_tracks:
                found += self._peaks(r[:, 0], r[:, 1], d)
        found = [c for c in found if min(abs(c - k) for k in known) > cfg.min_lane_gap_m / 2]
        extra: list[float] = []
        grew = True
        while grew:  # beside the band: next to a lane of the road, or to one found so
            grew = False
            for c in found:
                if c not in extra and min(abs(c - k) for k in known + extra) <= 2 * cfg.min_lane_gap_m:
                    extra.append(c)
                    grew = True
        extra = sorted(set(st.band_lanes) | set(round(c, 3) for c in extra))  # a lane once driven stays one
        if extra != st.band_lanes:
            st.band_lanes = extra
            self._mask.pop(0, None)

    def _grow(self, t: int) -> None:
        """Once a second of log time: the candidates looked at for another road (:func:`_new_roads`)."""
        st = self.st
        if t < st.next_road_ns or not st.cand:
            return
        st.next_road_ns = t + 1_000_000_000
        s = np.concatenate(st.cand)
        found = _new_roads(s, self._axes(), self.cfg)
        if not found:
            st.cand = [s]
            return
        for _, mask in found:
            self._add_road(s[mask], t)
        head = np.degrees(np.arctan2(s[:, 3], s[:, 2])) % 180.0
        free = np.ones(len(s), bool)
        for a in self._axes():
            free &= _axial_gap(head, a) > self.cfg.min_road_sep_deg / 2
        st.cand = [s[free]] if free.any() else []

    def _peaks(self, off: np.ndarray, ids: np.ndarray, d: int) -> list[float]:
        """Lane centres from the offsets of one direction's moving samples, lane 1 first. Each track
        weighs one in the histogram however long it was seen, and a peak is a lane only where
        ``min_lane_tracks`` tracks drove it: one vehicle driving the hard shoulder, or long in view
        on an offset of its own, makes no lane."""
        cfg = self.cfg
        b = np.floor(off / cfg.lane_bin_m).astype(int)
        lo = int(b.min())
        _, inv, per = np.unique(ids, return_inverse=True, return_counts=True)
        counts = np.bincount(b - lo, weights=1.0 / per[inv]).astype(float)
        smooth = np.convolve(counts, np.ones(5) / 5, mode="same")
        order = np.argsort(-smooth, kind="stable")
        gap = cfg.min_lane_gap_m / cfg.lane_bin_m
        peaks: list[int] = []
        for i in order:
            if smooth[i] < 0.15 * smooth[order[0]]:
                break
            if all(abs(i - p) >= gap for p in peaks):
                peaks.append(int(i))
        # each peak refined to the mean offset of the tracks within a lane half-width of it
        centres = []
        for p in peaks:
            c = (lo + p + 0.5) * cfg.lane_bin_m
            at = np.abs(off - c) <= cfg.min_lane_gap_m / 2
            if len(np.unique(ids[at])) < cfg.min_lane_tracks:
                continue
            centres.append(round(float(np.average(off[at], weights=1.0 / per[inv][at])), 6))  # each track weighs one
        centres.sort()
        # lane 1 is the rightmost in the direction of travel: lowest offset going +along
        return centres if d > 0 else centres[::-1]

    def _view(self, ctx) -> list[float]:
        """The reference frame's ground rectangle (x0, x1, y0, y1), m."""
        g = ctx.ref_to_ground(np.array([[0.0, 0.0], [ctx.width, ctx.height]]))
        return [float(min(g[:, 0])), float(max(g[:, 0])), float(min(g[:, 1])), float(max(g[:, 1]))]

    def _cells(self, along: np.ndarray, off: np.ndarray, m=None):
        m = self.st.model if m is None else m
        i = np.floor((along - m.grid_origin[0]) / self.cfg.grid_m).astype(np.int64)
        j = np.floor((off - m.grid_origin[1]) / self.cfg.grid_m).astype(np.int64)
        ok = (i >= 0) & (i < m.grid_shape[0]) & (j >= 0) & (j < m.grid_shape[1])
        return i, j, ok

    def _teach(self, x, y, vx, vy, ids, t) -> None:
        """Moving samples into the carriageway grid (layer 0: motion along the axis, 1: across): each
        cell counts the *passes* of tracks over it. The path from a track's last taught sample (up
        to 1 s and 30 m before) is drawn as points every half cell, so that a fast vehicle marks
        every cell it drives over, not one in three, and a track stays in a cell counts once."""
        st, g = self.st, self.cfg.grid_m
        self._collect(x, y, vx, vy, ids, t)
        self._lanes_later(x, y, vx, vy, ids)
        self._band_later(x, y, vx, vy, ids, int(np.max(t)) if np.size(t) else 0)
        px, py, pvx, pvy, pid = [], [], [], [], []
        for k, (vid, xk, yk, tk) in enumerate(zip(ids.tolist(), x.tolist(), y.tolist(), np.broadcast_to(t, x.shape).tolist())):
            last = st.taught.get(vid)
            n = 0
            if last is not None and 0 < tk - last[2] <= 1e9:
                d = math.hypot(xk - last[0], yk - last[1])
                if 0 < d <= 30.0:
                    u = np.arange(1, int(d / (g / 2)) + 1) * (g / 2) / d
                    u = u[u < 1.0]
                    px.append(last[0] + u * (xk - last[0]))
                    py.append(last[1] + u * (yk - last[1]))
                    n = len(u)
            px.append(np.array([xk]))
            py.append(np.array([yk]))
            pvx.append(np.full(n + 1, vx[k]))
            pvy.append(np.full(n + 1, vy[k]))
            pid.append(np.full(n + 1, vid, np.int64))
            st.taught[vid] = [xk, yk, tk, last[3] if last is not None else -1]
        if not px:
            return
        x, y, vx, vy, pid = (np.concatenate(a) for a in (px, py, pvx, pvy, pid))
        # at a junction each point teaches the road whose axis its heading is nearest; cells numbered
        # through the roads' grids one after the other
        road = self._nearest(vx, vy)
        i, j = np.zeros(len(x), np.int64), np.zeros(len(x), np.int64)
        ok, layer, cell = np.zeros(len(x), bool), np.zeros(len(x), np.int64), np.full(len(x), -1, np.int64)
        base = 0
        for k in range(1 + len(st.roads)):
            g, grid = self._geom(k)
            sel = road == k
            if sel.any():
                along, across = road_coords(x[sel], y[sel], g.angle_deg)
                va, vc = road_coords(vx[sel], vy[sel], g.angle_deg)
                ik, jk, okk = self._cells(along, across - np.polyval(g.centreline, along), g)
                lk = (np.abs(vc) > np.abs(va)).astype(np.int64)
                i[sel], j[sel], ok[sel], layer[sel] = ik, jk, okk, lk
                cell[sel] = np.where(okk, base + (lk * g.grid_shape[0] + ik) * g.grid_shape[1] + jk, -1)
            base += grid.size
        # a pass: a track's point in another cell than its point before (the last one of its previous call too)
        prev = np.r_[-2, cell[:-1]]
        same_track = np.r_[False, pid[1:] == pid[:-1]]
        first_of = ~same_track
        prev[first_of] = [st.taught[v][3] for v in pid[first_of].tolist()]
        new = ok & (cell != prev)
        for v, c in zip(pid[~np.r_[same_track[1:], False]].tolist(), cell[~np.r_[same_track[1:], False]].tolist()):
            st.taught[v][3] = int(c)  # each track's last cell
        for k in range(1 + len(st.roads)):
            sel = new & (road == k)
            if not sel.any():
                continue
            grid = self._geom(k)[1]
            li, ii, jj = layer[sel], i[sel], j[sel]
            before = grid[li, ii, jj]
            np.add.at(grid, (li, ii, jj), 1)
            # the widened mask changes only where a cell has just reached its count of passes
            need = np.where(li == 0, self.cfg.min_samples, self.cfg.min_cross_passes)
            if ((before < need) & (grid[li, ii, jj] >= need)).any():
                self._mask.pop(k, None)

    def _hits(self, k: int = 0) -> np.ndarray:
        """Cells of road ``k``'s grid passed often enough: ``min_samples`` passes along the axis,
        ``min_cross_passes`` across."""
        g = self._geom(k)[1]
        return np.stack([g[0] >= self.cfg.min_samples, g[1] >= self.cfg.min_cross_passes])

    def _carriageway(self, k: int = 0) -> np.ndarray:
        """The learned grid widened: ``reach_m`` along each layer's motion, ``margin_m`` across it;
        motion along the axis counts only within the lanes' band (the outer lanes' centres and
        ``max_lane_offset_m`` + ``margin_m``; the lanes learned, and those driven since beside them:
        :meth:`_band_later`): a tracker sliding along a row of solar panels on a roof moves like
        traffic, but not where the road's lanes are."""
        if k not in self._mask:
            from scipy.ndimage import maximum_filter

            cfg, m = self.cfg, self._geom(k)[0]
            hit = self._hits(k)
            r = max(0, int(round(cfg.reach_m / cfg.grid_m)))
            w = max(0, int(round(cfg.margin_m / cfg.grid_m)))
            centres = [c for cs in m.lanes.values() for c in cs]
            if centres and not self.st.roads:  # a junction's roads: their lanes are learned from a few vehicles each
                centres += self.st.band_lanes  # lanes driven since, beside them (_band_later)
                half = cfg.max_lane_offset_m + cfg.margin_m
                off = m.grid_origin[1] + (np.arange(m.grid_shape[1]) + 0.5) * cfg.grid_m
                band = (off >= min(centres) - half) & (off <= max(centres) + half)
                hit = hit.copy()
                hit[0, :, ~band] = False
            along = maximum_filter(hit[0], size=(2 * r + 1, 2 * w + 1), mode="constant")
            cross = maximum_filter(hit[1], size=(2 * w + 1, 2 * r + 1), mode="constant")
            self._mask[k] = along | cross
        return self._mask[k]

    def on_road(self, x: np.ndarray, y: np.ndarray, ctx) -> np.ndarray:
        """Per ground point: on the carriageway (given, or learned so far)?"""
        cfg, m = self.cfg, self.st.model
        if cfg.carriageway_m is not None:
            return inside(np.asarray(cfg.carriageway_m, float), x, y)
        if cfg.carriageway_lonlat is not None:
            if self._poly is None:
                self._poly = self._placed(ctx)
            return inside(self._poly, x, y)
        if cfg.carriageway_px is not None:
            if self._poly is None:
                self._poly = ctx.ref_to_ground(np.asarray(cfg.carriageway_px, float))
            return inside(self._poly, x, y)
        if m.carriageway == "none":
            return np.ones(len(x), bool)
        res = np.zeros(len(x), bool)
        for k in range(1 + len(self.st.roads)):  # a junction's: on any of its roads
            g = self._geom(k)[0]
            along, across = road_coords(x, y, g.angle_deg)
            i, j, ok = self._cells(along, across - np.polyval(g.centreline, along), g)
            mask = self._carriageway(k)
            res[ok] |= mask[i[ok], j[ok]]
        return res

    def _placed(self, ctx) -> np.ndarray:
        """The GeoJSON carriageway (WGS84) as a polygon in the run's ground frame, through its anchor."""
        if ctx.anchor is None:
            src = self.cfg.carriageway_geojson or "carriageway_lonlat"
            raise BadInput(f"[road] carriageway_geojson = {src}: the run's ground frame has no place on the Earth "
                           f"({ctx.anchor_why or 'no GPS anchor'}); give the carriageway as carriageway_m or carriageway_px")
        from harpy.schemas.geo import from_wgs84

        pts = np.asarray(self.cfg.carriageway_lonlat, float)
        x, y = from_wgs84(ctx.anchor, pts[:, 1], pts[:, 0])
        return np.stack([x, y], axis=1)

    def _stretch(self) -> list[float] | None:
        """Along-axis interval over which the whole carriageway band is inside the reference view,
        less ``edge_margin_m`` at each end; where the band is wider than what the view holds, the
        interval its centre line is seen along (``Model.note`` says so); None where nothing is left."""
        cfg, m = self.cfg, self.st.model
        offs = [c for cs in m.lanes.values() for c in cs]
        half = cfg.max_lane_offset_m
        if offs:
            got = self._seen_along((min(offs) - half, max(offs) + half))
            if got is not None:
                return got
            m.note = "the carriageway is wider than the view holds: the stretch is where its centre line is seen"
            return self._seen_along((0.5 * (min(offs) + max(offs)),) * 2)
        return self._seen_along((0.0, 0.0))

    def _seen_along(self, band: tuple[float, float]) -> list[float] | None:
        cfg, m = self.cfg, self.st.model
        x0, x1, y0, y1 = self.st.reference
        a = math.radians(m.angle_deg)
        c, s = math.cos(a), math.sin(a)
        lo, hi = -math.inf, math.inf
        for off in band:
            # the line (along u, across off + centreline(u)): straight axis assumed for the bounds
            off = off + float(np.polyval(m.centreline, 0.0))
            # point = u (c, s) + off (-s, c); inside x0..x1 and y0..y1
            for p0, dp, lo_b, hi_b in ((-off * s, c, x0, x1), (off * c, s, y0, y1)):
                if abs(dp) < 1e-12:
                    if not lo_b <= p0 <= hi_b:
                        return None
                    continue
                u0, u1 = sorted(((lo_b - p0) / dp, (hi_b - p0) / dp))
                lo, hi = max(lo, u0), min(hi, u1)
        lo, hi = lo + cfg.edge_margin_m, hi - cfg.edge_margin_m
        return [float(lo), float(hi)] if hi > lo else None

    # -- emitting ------------------------------------------------------------------------------
    def _emit(self, tr: Tracks, drives: np.ndarray | None) -> list:
        cfg, st, m = self.cfg, self.st, self.st.model
        n = len(tr)
        if n == 0:
            empty = np.zeros(0)
            out = replace(tr, direction=np.zeros(0, np.int8), lane=np.zeros(0, np.int8), along_m=empty, across_m=empty,
                          road=np.zeros(0, np.int8), length_m=empty, width_m=empty)
            return [out, VehicleSamples(t_ns=tr.ctx.t_ns, id=tr.id, x_m=empty, direction=out.direction, lane=out.lane,
                                        info=_info(tr.ctx))]
        along, across = road_coords(tr.x_m, tr.y_m, m.angle_deg)
        off = across - np.polyval(m.centreline, along)
        va, _ = road_coords(tr.vx_mps, tr.vy_mps, m.angle_deg)
        # direction: the net displacement along the axis once clear (stable through stop-and-go), else the velocity
        firsts = [st.first[v] for v in tr.id.tolist()]  # every track of a frame was seen by _movement (see State.first)
        fx, fy = np.array([f[0] for f in firsts]), np.array([f[1] for f in firsts])
        moved = np.array([bool(f[3]) for f in firsts])
        net, _ = road_coords(tr.x_m - fx, tr.y_m - fy, m.angle_deg)
        # not clear yet (a vehicle standing in a queue since it was first seen): the direction of
        # the lane it stands in, where its offset is in the lanes of one direction only; else the velocity
        in_lane = {d: np.abs(off[:, None] - np.array(c)[None, :]).min(1) <= cfg.max_lane_offset_m
                   for d, c in m.lanes.items() if c}
        pos, neg = in_lane.get(1, np.zeros(n, bool)), in_lane.get(-1, np.zeros(n, bool))
        unclear = np.where(pos & ~neg, 1, np.where(neg & ~pos, -1, np.where(va >= 0, 1, -1)))
        direction = np.where(np.abs(net) >= cfg.direction_min_m, np.where(net > 0, 1, -1), unclear).astype(np.int8)
        lanes = np.zeros(n, np.int8)
        for d, centres in m.lanes.items():
            if not centres:
                continue
            c = np.array(centres)
            sel = direction == d
            dist = np.abs(off[sel, None] - c[None, :])
            k = dist.argmin(1)
            lanes[sel] = np.where(dist[np.arange(len(k)), k] <= cfg.max_lane_offset_m, k + 1, 0)
        if m.learned and drives is not None:  # a held-back frame (None) taught the grid while learning
            teach = drives & moved & (tr.speed_kmh >= cfg.teach_kmh)
            if teach.any():
                self._teach(tr.x_m[teach], tr.y_m[teach], tr.vx_mps[teach], tr.vy_mps[teach], tr.id[teach], tr.ctx.t_ns)
            if m.carriageway == "learned":
                self._grow(tr.ctx.t_ns)
        on = self.on_road(tr.x_m, tr.y_m, tr.ctx) if cfg.exclude_off_road else np.ones(n, bool)
        # driven through while it stood, and not driven off since (a vehicle that drives off was one)
        through = np.array([vid in st.through for vid in tr.id.tolist()], bool) & ~moved
        # counted over the track so far, decide_s beyond this frame: its first frames are decided too
        flicker = np.array([not f[3] and not f[8] and f[6] < cfg.min_measured * f[5] for f in firsts], bool)
        brief = np.array([f[2] - f[7] < cfg.min_track_s * 1e9 for f in firsts], bool)
        # shorter than decide_s in all, never drove, missed in some of its frames: a fragment or a flicker
        # (a track that got confirm_m from where it was first seen moved through the view: a vehicle)
        unconfirmed = np.array([not f[3] and f[2] - f[7] < cfg.decide_s * 1e9 and f[6] < cfg.confirm_measured * f[5]
                                and math.hypot(f[4][-1][1] - f[0], f[4][-1][2] - f[1]) < cfg.confirm_m for f in firsts], bool)
        ex, ey, angle, vx, vy = self._extents(tr)
        road = np.select([~on, through, flicker, brief, unconfirmed, self._oversize(ex, ey, vx, vy, angle)],
                         [OFF_CARRIAGEWAY, PASSED_THROUGH, INTERMITTENT, BRIEF, UNCONFIRMED, OVERSIZE], 0).astype(np.int8)
        # a track that has neither driven nor got away from where it was first seen keeps the reason it was
        # first left out for: a thing standing beside the road that a coast carries onto the carriageway, a
        # crossing's stripes found again, is not a vehicle there (a vehicle under trees, measured too seldom
        # to "drive", still gets away)
        held = np.array([0 if f[8] else f[9] for f in firsts], np.int8)
        road = np.where((road == 0) & ~moved & (held > 0), held, road).astype(np.int8)
        for i, (f, r, mv) in enumerate(zip(firsts, road.tolist(), moved.tolist())):
            if r in (OFF_CARRIAGEWAY, PASSED_THROUGH, INTERMITTENT, OVERSIZE) and not mv and not f[9]:
                f[9] = r
                if r == INTERMITTENT:  # where a flicker stood, a standing track found later is that clutter again
                    st.spots = (st.spots + [[float(tr.x_m[i]), float(tr.y_m[i]), tr.ctx.t_ns, int(tr.id[i])]])[-1000:]
        keep = road == 0
        length, width = self._dims(tr, ex, ey, angle)
        out = replace(tr, direction=direction, lane=lanes, along_m=along, across_m=off, road=road, length_m=length,
                      width_m=width)
        samples = VehicleSamples(t_ns=tr.ctx.t_ns, id=tr.id[keep], x_m=along[keep], direction=direction[keep],
                                 lane=lanes[keep], info=_info(tr.ctx))
        return [out, samples]

    def _extents(self, tr: Tracks) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        """(ex, ey, angle, vx, vy): the boxes' ground extents along the x and y of the frame their boxes
        are axis-aligned in, m, the road's angle and the tracks' velocities in that frame. The ground
        frame's; the road frame's where the tracker worked in it (``Tracks.road_wh_m``: a diagonal
        vehicle's tight box, the road near the frame's axes)."""
        if tr.road_wh_m is not None:
            Q = tr.ctx.ground_turn()  # run's ground frame -> the road frame's
            v = np.c_[tr.vx_mps, tr.vy_mps] @ Q.T
            return tr.road_wh_m[:, 0], tr.road_wh_m[:, 1], self.st.model.angle_deg + tr.ctx.turn_deg, v[:, 0], v[:, 1]
        g = tr.ctx.to_ground(np.concatenate([tr.xyxy[:, :2], tr.xyxy[:, 2:]]))
        ex, ey = np.abs(g[len(tr):] - g[:len(tr)]).T
        return ex, ey, self.st.model.angle_deg, tr.vx_mps, tr.vy_mps

    def _dims(self, tr: Tracks, ex: np.ndarray, ey: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """Length and width of each box along and across the road (:func:`box_dims`, the road at
        ``angle_deg`` to the boxes' axes); NaN for a coasting track (its box is the filter's, not a
        measurement) and a box cut by the frame's edge."""
        length, width = box_dims(ex, ey, angle_deg)
        W, H = tr.ctx.width, tr.ctx.height
        x0, y0, x1, y1 = tr.xyxy.T
        cut = (x0 < 1) | (y0 < 1) | (x1 > W - 1) | (y1 > H - 1) | ~tr.measured
        return np.where(cut, np.nan, length), np.where(cut, np.nan, width)

    def _oversize(self, ex: np.ndarray, ey: np.ndarray, vx: np.ndarray, vy: np.ndarray, angle_deg: float) -> np.ndarray:
        """Boxes no vehicle fills: across the road wider than ``max_width_m`` or along it longer than
        ``max_length_m`` (a road within 15 degrees of an image axis: the box is the footprint), else
        larger than the axis-aligned box of a vehicle of those sizes at the road's angle. Near an image
        axis a track moving at 5 km/h or more along the other image axis (a cross street's vehicle at a
        junction) is measured along and across its own travel, not the road's."""
        cfg = self.cfg
        c, s = abs(math.cos(math.radians(angle_deg))), abs(math.sin(math.radians(angle_deg)))
        if near_image_axis(angle_deg):  # the road's angle to the boxes' axes (_extents)
            along_x = np.full(len(ex), c >= s)  # the road along the image's x axis, or its y axis
            moving = np.hypot(vx, vy) >= 5.0 / 3.6
            along_x = np.where(moving, np.abs(vx) >= np.abs(vy), along_x)
            along, across = np.where(along_x, ex, ey), np.where(along_x, ey, ex)
            return (across > cfg.max_width_m) | (along > cfg.max_length_m)
        L, w = cfg.max_length_m, cfg.max_width_m
        return ex * ey > (L * c + w * s) * (L * s + w * c)

    def record(self) -> dict | None:
        """The learned road for run.json (None before anything was seen)."""
        m = self.st.model
        if m is None:
            return None
        grid = self.st.grid
        return {"learned": m.learned, "why_not": m.why or None, "note": m.note or None, "angle_deg": round(m.angle_deg, 4),
                "angle_source": m.angle_source, "centreline": [round(c, 8) for c in m.centreline],
                "lanes": {("+1" if d > 0 else "-1"): [round(c, 3) for c in cs] for d, cs in sorted(m.lanes.items())},
                "x_range_m": m.x_range_m, "moving_tracks_learned_from": m.moving_tracks, "carriageway": m.carriageway,
                "carriageway_cells": (sum(int(self._carriageway(k).sum()) for k in range(1 + len(self.st.roads)))
                                      if m.carriageway == "learned" and grid is not None else None),
                "grid_m": self.cfg.grid_m,
                # a junction's other roads, where it has them
                **({"roads": [{"angle_deg": round(r.angle_deg, 4), "centreline": [round(c, 8) for c in r.centreline],
                               "lanes": {("+1" if d > 0 else "-1"): [round(c, 3) for c in cs] for d, cs in sorted(r.lanes.items())},
                               "tracks_learned_from": r.tracks, "learned_at_s": round((r.t_ns - self.st.t_first) / 1e9, 3)}
                              for r in self.st.roads]} if self.st.roads else {})}


def _info(ctx) -> dict:
    """The per-frame values the frames table carries (altitude, GSD, registration)."""
    (a, b, _), (c, d, _) = ctx.A_ref.tolist()
    return {"frame": ctx.index, "altitude_m": ctx.altitude_m, "gsd_m_per_px": ctx.gsd_m,
            "reg_scale": math.sqrt(abs(a * d - b * c)), "reg_ok": ctx.reg_ok}

"""Fundamental diagrams fitted to Edie windows or any table of flow, density and speed.

Models (speed as a function of density k; flow q = k v):

* Greenshields (1935): ``v = vf (1 - k / kj)``
* triangular, Newell-Daganzo: ``q = min(vf k, w (kj - k))``
* Underwood (1961): ``v = vf exp(-k / kc)``
* S3, Cheng et al. (2021): ``v = vf / (1 + (k / kc)^m)^(2 / m)``

and the field's others (``harpy fd`` fits all eleven; ``harpy run`` the four above, ``RUN_MODELS``):

* Greenberg (1959): ``v = vc ln(kj / k)``: capacity vc kj / e at kj / e, wave speed vc; the speed
  grows without bound as k -> 0, so it has **no free-flow speed** (None) and is never best
* Newell (1961) / Franklin: ``v = vf (1 - exp(-(w / vf)(kj / k - 1)))``: wave speed w at kj
* Van Aerde (1995), single regime, 4 parameters: ``k = 1 / (c1 + c2 / (vf - v) + c3 v)``, fitted as
  vf, vc / vf, capacity as a share of the largest that keeps density falling with speed, and kj
  (``_van_aerde_c``); capacity qc at speed vc, wave speed ``1 / ((c2 / vf^2 + c3) kj)``
* Drake (1967): ``v = vf exp(-(k / kc)^2 / 2)``: capacity vf kc / sqrt(e); no jam density
* Del Castillo & Benitez (1995), as compared by Wang et al. (2011) and Qu et al. (2015):
  ``v = vf (1 - exp(1 - exp((c / vf)(kj / k - 1))))``: wave speed c at kj. (The form
  ``vf (1 - exp((c / vf)(1 - kj / k)))`` sometimes given under this name is Newell's, above.)
* Edie (1961), two regimes: ``v = vf exp(-k / k0)`` up to a breakpoint kb, Greenberg's
  ``vc ln(kj / k)`` above it, continuous at kb (vc follows); wave speed vc
* S3 joint estimation (``s3_joint``): the S3 curve fitted to speed *and* flow, Cheng et al.'s
  (2021) objective ``sum (v_hat - v)^2 + var(v) / var(q) (k v_hat - q)^2`` (their code's
  ``S3_joint_estimation``), with the measured flow q where ``fit`` is given it (else q = k v),
  and here with the Qu weights unless ``weighted=False`` (then it is theirs exactly). Per
  observation it is ``(1 + s k^2) (v_hat - v_j)^2`` plus a constant, s = var(v) / var(q), v_j
  the speed pulled towards q / k: one more weighted least squares on the same grid

Capacity and critical density of Newell, Del Castillo and Edie are the numerical maximum of
``k v(k)`` (``_peak``); the others' closed forms are checked against it in the tests.

Fitting follows Qu, Wang & Zhang (2015): least squares on speed, each observation weighted by
the inverse of the number of observations in its density bin, so that the many free-flow
observations do not drag the congested branch (plain least squares, ``weighted=False``, is kept
for comparison).

**Physical or flagged.** Every fit is checked against per-lane ranges from traffic physics
(``Physics``; a table is one lane unless told, a run's windows know their lanes), those of a
facility type (``FACILITIES``: any road, a freeway, an urban street; ``auto`` takes urban where
the observed speeds' 95th percentile is below ``URBAN_BELOW_KMH``, else any road). Each
parameter has a hard limit (the optimiser's bound: jam density at most 250 veh/km/lane, vehicles
3.5 m long with 0.5 m gaps) and a plausible range; a model is *best* only if it converged, no
parameter sits on a hard limit, every derived value is plausible, and the data cover both
branches of its diagram: enough observations well below its critical density (the free-flow
branch) and well above it (the congested branch). A critical density beyond the densest
observation, say, is an extrapolation: its capacity is the model's guess, not a measurement.
Among the models that qualify the lowest weighted RMSE of speed on held-out data wins (5 folds
of blocks, each fitted on the other four: more parameters win only where they predict better);
where none qualifies there is no ``best`` and ``why_no_best`` says why, with ``why_not_best`` on
each model.

**Uncertainty.** A bootstrap of ``n_boot`` resamples (fixed seed) over *blocks* of
observations where the data have them (a run's time windows, a table's contiguous rows or a
column of day or station), else over rows; each resample is refitted from the full fit (a warm
start) on the sufficient statistics of a fine density grid (``bin_vpkm / 20`` wide: count,
sum and sum of squares of speed per node), so a resample costs the same for 1,000 rows as for
a million. Beside each model's 95% interval the result gives the spread of capacity and
critical density across the physical models: the choice of model is often the larger error.

Reported for each model: free-flow speed (km/h), critical density (veh/km), capacity (veh/h),
jam density (veh/km; None where the model has none), backward wave speed (km/h, the slope of
the congested branch at jam density; None likewise), the weighted RMSE of speed, the checks and
``extrapolated`` (the values the data do not reach).

>>> import numpy as np
>>> k = np.linspace(2, 120, 400); v = 105 / (1 + (k / 30) ** 2.5) ** 0.8
>>> res = fit(k, v, models=("s3",), cfg=FitConfig(n_boot=0))
>>> res["best"], round(res["models"]["s3"]["critical_density_vpkm"])
('s3', 30)
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import polars as pl
from scipy import sparse
from scipy.optimize import least_squares

from harpy.streams.errors import BadInput

# the four ``harpy run`` fits (fast and robust on a run's few hundred windows)
RUN_MODELS = ("greenshields", "triangular", "underwood", "s3")
# every model ``harpy fd`` knows: the four and the field's others
MODELS = RUN_MODELS + ("greenberg", "newell", "van_aerde", "drake", "del_castillo", "edie", "s3_joint")

PARAMS = {"greenshields": ("vf", "kj"), "triangular": ("vf", "w", "kj"), "underwood": ("vf", "kc"),
          "s3": ("vf", "kc", "m"), "greenberg": ("vc", "kj"), "newell": ("vf", "w", "kj"),
          "van_aerde": ("vf", "vc_over_vf", "qc_share", "kj"), "drake": ("vf", "kc"), "del_castillo": ("vf", "c", "kj"),
          "edie": ("vf", "k0", "kb_over_kj", "kj"), "s3_joint": ("vf", "kc", "m")}

KMH_PER_MPH = 1.609344
KM_PER_MI = 1.609344

JAM_PER_LANE_VPKM = 250.0
# fewer blocks than this and a block bootstrap's resamples are a handful of combinations
MIN_BLOCKS = 10
# up to this many observations the grid's fit is polished on every row; above it the grid's fit is
# the fit (its nodes are 0.1 veh/km wide: on bench.run's million rows the two agree to within 0.1% in
# every derived value, and the polish cost 4 of the 6 s of CPU of the fit without the bootstrap)
POLISH_MAX_ROWS = 200_000


@dataclass(frozen=True)
class Physics:
    """Per-lane ranges from traffic physics; flows and densities scale with the lanes.

    ``*_plausible`` ranges decide whether a model may be *best*; the hard limits bound the
    optimiser. Sources:

    * capacity 1,000-2,600 veh/h/lane: HCM 6th ed. (TRB 2016) puts base freeway capacity at
      2,250-2,400 pc/h/ln (free-flow 55-75 mi/h) and multilane highways at 1,900-2,300;
      measured loop capacities are 1,800-2,400 (Cassidy & Bertini 1999); 1,000 leaves room for
      heavy vehicles, rain and urban roads, 2,600 for the best-measured freeway lanes.
    * jam density 100-200 veh/km/lane: 1 km over a standing vehicle of 4-5 m plus a gap of
      1-5 m (HCM's 190 pc/mi/ln is 118 veh/km); hard limit 250 (3.5 m cars, 0.5 m gaps).
    * backward wave speed 10-25 km/h: 15-20 km/h measured by Newell (1993), Cassidy & Windover
      (1995), Coifman & Wang (2005), Chiabaut et al. (2009); hard limits 1-100.
    * critical density 12-50 veh/km/lane: capacity over the speed at capacity (HCM: 45 pc/mi/ln
      = 28 veh/km at capacity; 1,000 veh/h at 80 km/h to 2,600 at 52 km/h).
    * free-flow speed 30-150 km/h (urban arterials to unrestricted motorways; HCM freeways
      88-121 km/h), and at most ``free_flow_over_p95`` times the 95th percentile of the observed
      speeds: a free-flow speed well above what light traffic drives is the model's shape (Underwood's
      exponential reaches its free-flow speed only at zero density), not the road's.
    """

    # which facility's ranges these are (``FACILITIES``; ``road`` is any road: the ranges above)
    facility: str = "road"
    free_flow_kmh: tuple[float, float] = (30.0, 150.0)
    capacity_vphpl: tuple[float, float] = (1000.0, 2600.0)
    critical_vpkmpl: tuple[float, float] = (12.0, 50.0)
    jam_vpkmpl: tuple[float, float] = (100.0, 200.0)
    wave_kmh: tuple[float, float] = (10.0, 25.0)
    free_flow_over_p95: float = 1.15
    # HCM's base freeway capacity (2,250-2,400 pc/h/ln) and measured loop capacities (from 1,800): a best
    # model outside it is kept where physical, and the result says how the observed flows compare
    base_capacity_vphpl: tuple[float, float] = (1800.0, 2400.0)
    hard_free_flow_kmh: tuple[float, float] = (5.0, 250.0)
    hard_wave_kmh: tuple[float, float] = (1.0, 100.0)
    hard_jam_vpkmpl: float = JAM_PER_LANE_VPKM
    # a branch is covered by at least max(branch_min_obs, branch_min_frac x n) observations
    # below (free flow) or above (congested) the critical density by branch_margin
    branch_min_obs: int = 3
    branch_min_frac: float = 0.01
    branch_margin: float = 0.2

    def ranges(self, lanes: float) -> dict:
        """The plausible ranges for ``lanes`` lanes, by derived value."""
        L = float(lanes)
        return {"free_flow_speed_kmh": list(self.free_flow_kmh),
                "capacity_vph": [self.capacity_vphpl[0] * L, self.capacity_vphpl[1] * L],
                "critical_density_vpkm": [self.critical_vpkmpl[0] * L, self.critical_vpkmpl[1] * L],
                "jam_density_vpkm": [self.jam_vpkmpl[0] * L, self.jam_vpkmpl[1] * L],
                "wave_speed_kmh": list(self.wave_kmh)}


# Facility types: the ranges a best model must keep to depend on the road. ``road`` (any road, the
# default where the data look like one: ``Physics`` above); ``freeway``: HCM's basic freeway segment,
# capacity 1,800-2,400 veh/h/lane (base 2,250-2,400 pc/h/ln; measured loop capacities from 1,800,
# Cassidy & Bertini 1999), free flow 70-150 km/h, critical density 15-50 veh/km/lane; ``urban``: an
# arterial or urban street with signals, where a lane discharges at a saturation flow of about
# 1,900 veh/h of green (HCM) times a green share of 0.2-1, capacity 400-1,900 veh/h/lane, free flow
# 15-90 km/h, critical density 8-70 veh/km/lane (1,900 veh/h at 27 km/h); jam density and wave
# speed are the same physics everywhere (standing vehicles, drivers' reaction).
FACILITIES = {
    "road": Physics(),
    "freeway": Physics(facility="freeway", free_flow_kmh=(70.0, 150.0), capacity_vphpl=(1800.0, 2400.0),
                       critical_vpkmpl=(15.0, 50.0)),
    "urban": Physics(facility="urban", free_flow_kmh=(15.0, 90.0), capacity_vphpl=(400.0, 1900.0),
                     critical_vpkmpl=(8.0, 70.0)),
}
# ``auto``: urban where the 95th percentile of the observed speeds is below this (light traffic on an
# arterial drives its 50-60 km/h limit; a freeway's lightest windows drive 90 or more), else road
URBAN_BELOW_KMH = 70.0


def facility_for(speed_kmh: np.ndarray, facility: str = "auto") -> tuple[str, str]:
    """The facility whose ranges apply (``FACILITIES``) and how it was chosen."""
    if facility != "auto":
        if facility not in FACILITIES:
            raise BadInput(f"unknown facility {facility!r}: give auto, {', '.join(FACILITIES)}")
        return facility, "given"
    v = np.asarray(speed_kmh, float)
    v = v[np.isfinite(v)]
    p95 = float(np.percentile(v, 95)) if len(v) else float("nan")
    if p95 < URBAN_BELOW_KMH:
        return "urban", (f"auto: the 95th percentile of the observed speeds ({p95:.1f} km/h) is below {URBAN_BELOW_KMH:g}, "
                         "an urban street's (give the facility if the data are a congested freeway's)")
    return "road", (f"auto: the 95th percentile of the observed speeds ({p95:.1f} km/h) is {URBAN_BELOW_KMH:g} or more; "
                    "the ranges of any road (give freeway for HCM's basic freeway segment)")


@dataclass(frozen=True)
class FitConfig:
    """``bin_vpkm``: density bin of the weighting; ``weighted``: Qu et al. weights or plain least
    squares; ``n_boot``: bootstrap resamples; ``seed``: their generator's seed; ``lanes``: how
    many lanes the flows and densities cover (the physical ranges scale with it; a table is one
    lane unless told); ``max_jam_vpkm``: the highest jam (and critical) density allowed, veh/km
    (default: ``physics.hard_jam_vpkmpl`` per lane); ``facility``: whose ranges a best model must
    keep to (``FACILITIES``, or ``auto`` from the observed speeds: ``facility_for``); ``physics``:
    other ranges than a facility's (where given, it wins over ``facility``)."""

    bin_vpkm: float = 2.0
    weighted: bool = True
    n_boot: int = 100
    seed: int = 0
    max_jam_vpkm: float | None = None
    lanes: float = 1.0
    facility: str = "auto"
    physics: Physics = field(default_factory=Physics)

    def jam_limit(self) -> float:
        return float(self.max_jam_vpkm) if self.max_jam_vpkm is not None else self.physics.hard_jam_vpkmpl * self.lanes


def _speed(model: str, p: np.ndarray, k: np.ndarray) -> np.ndarray:
    if model == "greenshields":
        vf, kj = p
        return np.maximum(vf * (1 - k / kj), 0.0)
    if model == "triangular":
        vf, w, kj = p
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.minimum(vf * k, w * np.maximum(kj - k, 0.0))
            return np.where(k > 0, q / np.maximum(k, 1e-9), vf)
    if model == "underwood":
        vf, kc = p
        return vf * np.exp(-k / kc)
    if model in ("s3", "s3_joint"):
        vf, kc, m = p
        return vf / (1 + (k / kc) ** m) ** (2 / m)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if model == "greenberg":
            vc, kj = p
            return np.maximum(vc * np.log(kj / np.maximum(k, 1e-9)), 0.0)
        if model == "newell":
            vf, w, kj = p
            return np.maximum(vf * (1 - np.exp(-(w / vf) * (kj / np.maximum(k, 1e-9) - 1))), 0.0)
        if model == "del_castillo":
            vf, c, kj = p
            return np.maximum(vf * (1 - np.exp(1 - np.exp((c / vf) * (kj / np.maximum(k, 1e-9) - 1)))), 0.0)
        if model == "drake":
            vf, kc = p
            return vf * np.exp(-0.5 * (k / kc) ** 2)
        if model == "van_aerde":
            return _van_aerde_speed(p, k)
        if model == "edie":
            vf, k0, b, kj = p
            kb = b * kj
            vc = vf * math.exp(-kb / k0) / math.log(1 / b)
            return np.where(k <= kb, vf * np.exp(-k / k0), np.maximum(vc * np.log(kj / np.maximum(k, 1e-9)), 0.0))
    raise ValueError(model)


def _van_aerde_c(p):
    """Van Aerde's (1995) c1, c2, c3 of (vf, vc / vf, qc as a share of its largest monotone value, kj).

    The model is ``k = 1 / (c1 + c2 / (vf - v) + c3 v)`` with c1 = vf (2 vc - vf) / (kj vc^2),
    c2 = vf (vf - vc)^2 / (kj vc^2), c3 = 1 / qc - vf / (kj vc^2): capacity qc at speed vc, jam
    density kj at v = 0. Density falls with speed only while qc < kj vc vf / (2 vf - vc); the
    parameter ``qc_share`` is qc over that limit, so every point of the box is a model."""
    vf, r, sh, kj = p
    vc = r * vf
    qc = sh * kj * vc * vf / (2 * vf - vc)
    return vf, vc, qc, kj, vf * (2 * vc - vf) / (kj * vc * vc), vf * (vf - vc) ** 2 / (kj * vc * vc), 1 / qc - vf / (kj * vc * vc)


def _van_aerde_speed(p, k):
    # c1 + c2 / (vf - v) + c3 v = 1 / k times (vf - v): a quadratic with one root in (0, vf) where k < kj
    vf, vc, qc, kj, c1, c2, c3 = _van_aerde_c(p)
    d = c1 - 1.0 / np.maximum(k, 1e-9)
    A, B, C = -c3, c3 * vf - d, d * vf + c2
    disc = np.sqrt(np.maximum(B * B - 4 * A * C, 0.0))
    qq = -0.5 * (B + np.where(B >= 0, disc, -disc))
    r2 = np.where(qq != 0, C / np.where(qq != 0, qq, 1.0), 0.0)
    if abs(A) < 1e-15:
        v = np.where(B != 0, -C / np.where(B != 0, B, 1.0), 0.0)
    else:
        r1 = qq / A
        v = np.where((r1 >= 0) & (r1 <= vf), r1, r2)
    return np.where(k >= kj, 0.0, np.clip(v, 0.0, vf))


def _peak(model: str, p: np.ndarray, k_hi: float) -> tuple[float, float]:
    """(critical density, capacity) of a model without a closed form: the maximum of k v(k) on (0, k_hi]."""
    ks = np.linspace(k_hi / 4000, k_hi, 4000)
    q = ks * _speed(model, p, ks)
    i = int(np.argmax(q))
    # refine on the neighbouring grid cells (the flow is smooth and single-peaked near its maximum)
    ks2 = np.linspace(ks[max(i - 1, 0)], ks[min(i + 1, len(ks) - 1)], 201)
    q2 = ks2 * _speed(model, p, ks2)
    j = int(np.argmax(q2))
    return float(ks2[j]), float(q2[j])


def derived(model: str, p: np.ndarray) -> dict:
    """Free-flow speed, critical density, capacity, jam density, backward wave speed of fitted parameters."""
    if model == "greenshields":
        vf, kj = p
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": kj / 2, "capacity_vph": vf * kj / 4,
                "jam_density_vpkm": kj, "wave_speed_kmh": vf}
    if model == "triangular":
        vf, w, kj = p
        kc = w * kj / (vf + w)
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": kc, "capacity_vph": vf * kc,
                "jam_density_vpkm": kj, "wave_speed_kmh": w}
    if model == "underwood":
        vf, kc = p
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": kc, "capacity_vph": vf * kc / math.e,
                "jam_density_vpkm": None, "wave_speed_kmh": None}
    if model in ("s3", "s3_joint"):
        vf, kc, m = p
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": kc, "capacity_vph": vf * kc / 2 ** (2 / m),
                "jam_density_vpkm": None, "wave_speed_kmh": None}
    if model == "greenberg":
        # v -> infinity as k -> 0: no free-flow speed; capacity at kj / e, where v = vc
        vc, kj = p
        return {"free_flow_speed_kmh": None, "critical_density_vpkm": kj / math.e, "capacity_vph": vc * kj / math.e,
                "jam_density_vpkm": kj, "wave_speed_kmh": vc}
    if model == "drake":
        vf, kc = p
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": kc, "capacity_vph": vf * kc * math.exp(-0.5),
                "jam_density_vpkm": None, "wave_speed_kmh": None}
    if model == "van_aerde":
        vf, vc, qc, kj, c1, c2, c3 = _van_aerde_c(p)
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": qc / vc, "capacity_vph": qc,
                "jam_density_vpkm": kj, "wave_speed_kmh": 1 / ((c2 / vf ** 2 + c3) * kj)}
    if model in ("newell", "del_castillo"):
        # both: slope -w (or -c) of the flow at jam density
        vf, w, kj = p
        kc, q = _peak(model, p, kj)
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": kc, "capacity_vph": q, "jam_density_vpkm": kj,
                "wave_speed_kmh": w}
    if model == "edie":
        vf, k0, b, kj = p
        kc, q = _peak(model, p, kj)
        return {"free_flow_speed_kmh": vf, "critical_density_vpkm": kc, "capacity_vph": q, "jam_density_vpkm": kj,
                "wave_speed_kmh": vf * math.exp(-b * kj / k0) / math.log(1 / b)}
    raise ValueError(model)


def bin_weights(k: np.ndarray, bin_width: float) -> np.ndarray:
    """Qu et al. (2015): each observation weighs 1 / (observations in its density bin), normalised to mean 1."""
    b = np.floor(k / bin_width).astype(np.int64)
    _, inv, counts = np.unique(b, return_inverse=True, return_counts=True)
    w = 1.0 / counts[inv]
    return w / w.mean()


def _start(model: str, k: np.ndarray, v: np.ndarray, cfg: FitConfig):
    """Starting point and hard bounds (lower, upper) of a model's parameters."""
    ph = cfg.physics
    vf0 = float(np.percentile(v, 95))
    kmax = float(k.max())
    kj0 = max(kmax * 1.2, 10.0)
    kc0 = max(float(np.percentile(k, 50)), kmax / 4, 1.0)
    hi_kj = max(cfg.jam_limit(), kmax * 1.01)
    lo_kj = min(max(kmax * 0.5, 1.0), hi_kj * 0.99)
    vlo, vhi = ph.hard_free_flow_kmh
    wlo, whi = ph.hard_wave_kmh
    if model == "greenshields":
        return [vf0, kj0], ([vlo, lo_kj], [vhi, hi_kj])
    if model == "triangular":
        return [vf0, 20.0, kj0], ([vlo, wlo, lo_kj], [vhi, whi, hi_kj])
    if model in ("underwood", "drake"):
        return [vf0, kc0], ([vlo, 0.5], [vhi, hi_kj])
    if model in ("s3", "s3_joint"):
        return [vf0, kc0, 2.0], ([vlo, 0.5, 0.3], [vhi, hi_kj, 30])
    if model == "greenberg":
        # vc, the speed at capacity, bounded like a free-flow speed
        return [max(vf0 / 3, vlo * 1.01), kj0], ([vlo, lo_kj], [vhi, hi_kj])
    if model in ("newell", "del_castillo"):
        return [vf0, 20.0, kj0], ([vlo, wlo, lo_kj], [vhi, whi, hi_kj])
    if model == "van_aerde":
        return [vf0, 0.8, 0.5, kj0], ([vlo, 0.3, 0.02, lo_kj], [vhi, 0.995, 0.999, hi_kj])
    if model == "edie":
        return [vf0, max(4 * kc0, 10.0), 0.2, kj0], ([vlo, 0.5, 0.02, lo_kj], [vhi, 50 * hi_kj, 0.9, hi_kj])
    raise ValueError(model)


ANALYTIC = ("greenshields", "triangular", "underwood", "s3", "s3_joint")  # the models _dspeed differentiates


def _dspeed(model: str, p: np.ndarray, k: np.ndarray) -> np.ndarray | None:
    """d speed / d parameters of ``model`` at densities ``k`` (rows: densities, columns: PARAMS), or
    None where the model has no closed form here (the fit then differences numerically).

    The four models of ``harpy run`` have one: their bootstrap refits are most of a run's FD time,
    and a numerical Jacobian costs a speed evaluation per parameter per step."""
    if model == "greenshields":
        vf, kj = p
        on = (vf * (1 - k / kj)) > 0
        return np.column_stack([np.where(on, 1 - k / kj, 0.0), np.where(on, vf * k / (kj * kj), 0.0)])
    if model == "triangular":
        vf, w, kj = p
        pos = k > 0
        kk = np.where(pos, k, 1.0)
        free = ~pos | (vf * k <= w * np.maximum(kj - k, 0.0))
        return np.column_stack([np.where(free, 1.0, 0.0),
                                np.where(free, 0.0, np.maximum(kj - k, 0.0) / kk),
                                np.where(free | (k >= kj), 0.0, w / kk)])
    if model == "underwood":
        vf, kc = p
        e = np.exp(-k / kc)
        return np.column_stack([e, vf * e * k / (kc * kc)])
    if model in ("s3", "s3_joint"):
        vf, kc, m = p
        r = k / kc
        u = r ** m
        b = 1 + u
        g = b ** (-2 / m)
        v = vf * g
        with np.errstate(divide="ignore", invalid="ignore"):
            ulog = np.where(r > 0, u * np.log(np.where(r > 0, r, 1.0)), 0.0)
        return np.column_stack([g, v * 2 * u / (kc * b), v * (2 / (m * m) * np.log(b) - (2 / m) * ulog / b)])
    return None


def _lsq(model, k, v, sw, x0, lo, hi, max_nfev):
    x0 = np.clip(np.asarray(x0, float), np.array(lo) + 1e-6, np.array(hi) - 1e-6)
    w = np.reshape(sw, (-1, 1)) if np.ndim(sw) else sw
    jac = (lambda p: w * _dspeed(model, p, k)) if model in ANALYTIC else "2-point"
    return least_squares(lambda p: sw * (_speed(model, p, k) - v), x0, jac=jac, bounds=(lo, hi), method="trf",
                         x_scale="jac", max_nfev=max_nfev)


def _on_bound(model, x, lo, hi):
    # a parameter on a bound is one the data do not fix: say so rather than trust it
    return [n for n, xi, a, b in zip(PARAMS[model], x, lo, hi)
            if abs(xi - a) <= 1e-3 * abs(a) + 1e-6 or abs(xi - b) <= 1e-3 * abs(b)]


class _Grid:
    """Observations gathered on a fine density grid nested in the weighting bins.

    Least squares on speed only needs, per node, the count, the sum and the sum of squares of
    the speeds there (the node's density is its observations' mean): a fit over G nodes equals
    the fit over every row up to the spread of density inside a node (``bin / sub`` wide)."""

    def __init__(self, k: np.ndarray, bin_vpkm: float, sub: int = 20):
        fine = np.floor(k / (bin_vpkm / sub)).astype(np.int64)
        nodes, self.node = np.unique(fine, return_inverse=True)
        self.G = len(nodes)
        _, self.bin_of_node = np.unique(nodes // sub, return_inverse=True)
        self.nbins = int(self.bin_of_node.max()) + 1
        cnt = np.bincount(self.node, minlength=self.G)
        self.k = np.bincount(self.node, k, minlength=self.G) / cnt

    def weights(self, n_g: np.ndarray, weighted: bool) -> np.ndarray:
        """Total Qu weight of each node's observations (normalised to mean 1 per observation)."""
        if not weighted:
            return n_g.astype(float)
        nb = np.bincount(self.bin_of_node, n_g, minlength=self.nbins)
        occupied = int((nb > 0).sum())
        with np.errstate(divide="ignore", invalid="ignore"):
            per_obs = np.where(nb > 0, 1.0 / nb, 0.0)[self.bin_of_node]
        return n_g * per_obs * (n_g.sum() / occupied)


def _grid_fit(model, grid, n_g, s_g, x0, lo, hi, weighted, max_nfev=200, mult=None):
    ok = n_g > 0
    A = grid.weights(n_g, weighted)[ok] * (1.0 if mult is None else mult[ok])
    vbar = s_g[ok] / n_g[ok]
    return _lsq(model, grid.k[ok], vbar, np.sqrt(A), x0, lo, hi, max_nfev)


def _block_labels(blocks, n: int):
    """Block index per row (0..nb-1) of labels, a block length (int) or None (every row a block)."""
    if blocks is None:
        return None
    if isinstance(blocks, (int, np.integer)):
        size = max(1, int(blocks))
        return np.arange(n) // size
    b = np.asarray(blocks)
    if len(b) != n:
        raise ValueError(f"blocks: {len(b)} labels for {n} observations")
    return np.unique(b, return_inverse=True)[1].ravel()


def _resample_stats(grid, v, labels, n_boot, seed, chunk_cells=4_000_000, v2=None):
    """Yield (count, sum of speed) per grid node of each of ``n_boot`` resamples, drawn by block
    (and the sum of ``v2`` too, as a third item, where given: the same resamples)."""
    rng = np.random.default_rng(seed)
    n = len(v)
    if labels is None:
        for _ in range(n_boot):
            idx = rng.integers(0, n, n)
            nd = grid.node[idx]
            out = (np.bincount(nd, minlength=grid.G).astype(float), np.bincount(nd, v[idx], minlength=grid.G))
            yield out if v2 is None else out + (np.bincount(nd, v2[idx], minlength=grid.G),)
        return
    nb = int(labels.max()) + 1
    key = labels.astype(np.int64) * grid.G + grid.node
    uk, inv = np.unique(key, return_inverse=True)
    rows, cols = uk // grid.G, uk % grid.G
    Mc = sparse.csr_matrix((np.bincount(inv).astype(float), (rows, cols)), shape=(nb, grid.G))
    Ms = sparse.csr_matrix((np.bincount(inv, v), (rows, cols)), shape=(nb, grid.G))
    M2 = None if v2 is None else sparse.csr_matrix((np.bincount(inv, v2), (rows, cols)), shape=(nb, grid.G))
    step = max(1, chunk_cells // nb)
    done = 0
    while done < n_boot:
        c = min(step, n_boot - done)
        draws = rng.integers(0, nb, (c, nb))
        counts = np.bincount((draws + np.arange(c)[:, None] * nb).ravel(), minlength=c * nb).reshape(c, nb)
        cn = np.asarray((Mc.T @ counts.T).T)
        cs = np.asarray((Ms.T @ counts.T).T)
        c2 = None if M2 is None else np.asarray((M2.T @ counts.T).T)
        for i in range(c):
            yield (cn[i], cs[i]) if c2 is None else (cn[i], cs[i], c2[i])
        done += c


def _branches(k: np.ndarray, v: np.ndarray, kc: float, vf: float, ph: Physics) -> dict:
    """Observations on each branch: free flow below (1 - margin) x kc; congested above (1 + margin)
    x kc and slower than (1 - margin / 2) x vf (dense but fast is not a queue)."""
    need = max(ph.branch_min_obs, int(math.ceil(ph.branch_min_frac * len(k))))
    n_free = int((k < kc * (1 - ph.branch_margin)).sum())
    n_cong = int(((k > kc * (1 + ph.branch_margin)) & (v < vf * (1 - ph.branch_margin / 2))).sum())
    return {"free_flow": n_free >= need, "congested": n_cong >= need, "free_flow_observations": n_free,
            "congested_observations": n_cong, "needed": need}


def _checks(model: str, r: dict, k: np.ndarray, v_p95: float, cfg: FitConfig) -> tuple[list[str], list[str], bool]:
    """(reasons the model cannot be best, values it extrapolates, whether its values are physical) of a
    fitted model ``r``: a value outside the plausible ranges, a free-flow speed beyond the observed
    speeds or none at all makes it unphysical; the other reasons are about what the data fix."""
    why, extra = [], []
    physical = True
    rng = cfg.physics.ranges(cfg.lanes)
    lane = "" if cfg.lanes == 1 else f" for {cfg.lanes:g} lanes"
    if not r["converged"]:
        why.append("did not converge")
    for name in r["at_bounds"]:
        why.append(f"parameter {name} on its hard limit ({r['params'][name]:.4g}): the data do not fix it")
    labels = {"free_flow_speed_kmh": ("free-flow speed", "km/h"), "capacity_vph": ("capacity", "veh/h"),
              "critical_density_vpkm": ("critical density", "veh/km"), "jam_density_vpkm": ("jam density", "veh/km"),
              "wave_speed_kmh": ("wave speed", "km/h")}
    for key, (lo, hi) in rng.items():
        x = r[key]
        if x is None:
            continue
        if not lo <= x <= hi:
            name, unit = labels[key]
            why.append(f"{name} {x:.4g} {unit} outside the plausible {lo:g}-{hi:g}{'' if unit == 'km/h' else lane}")
            physical = False
    vf = r["free_flow_speed_kmh"]
    if vf is None:
        why.append("no finite free-flow speed: the speed grows without bound as the density falls to zero")
        extra.append("free_flow_speed_kmh")
        physical = False
    elif vf > cfg.physics.free_flow_over_p95 * v_p95 and v_p95 > 0:
        why.append(f"free-flow speed {vf:.4g} km/h is {vf / v_p95:.2f}x the 95th percentile of the observed speeds "
                   f"({v_p95:.4g}): the model's shape, not the road's")
        physical = False
    b = r["branches"]
    kc = r["critical_density_vpkm"]
    if kc > k.max():
        why.append(f"critical density {kc:.4g} veh/km beyond the densest observation ({k.max():.4g}): capacity extrapolated")
        extra += ["critical_density_vpkm", "capacity_vph"]
    elif not b["congested"]:
        why.append(f"no congested branch: {b['congested_observations']} slowed observations above "
                   f"{1 + cfg.physics.branch_margin:g} x the critical density ({kc:.4g} veh/km), {b['needed']} needed")
        extra += ["critical_density_vpkm", "capacity_vph"]
    if not b["congested"]:
        extra += ["jam_density_vpkm", "wave_speed_kmh"]
    if not b["free_flow"]:
        why.append(f"no free-flow branch: {b['free_flow_observations']} observations below {1 - cfg.physics.branch_margin:g} x "
                   f"the critical density ({kc:.4g} veh/km), {b['needed']} needed")
        extra += ["free_flow_speed_kmh", "critical_density_vpkm", "capacity_vph"]
    if r["jam_density_vpkm"] is not None and r["jam_density_vpkm"] > k.max():
        extra += ["jam_density_vpkm"]
    return why, sorted(set(extra)), physical


# values no road produces: a row with one is a recording error, dropped and counted
MAX_SPEED_KMH = 400.0
MAX_DENSITY_PER_LANE_VPKM = 1000.0


def _dropped(k: np.ndarray, v: np.ndarray, lanes: float) -> tuple[np.ndarray, dict]:
    finite = np.isfinite(k) & np.isfinite(v)
    with np.errstate(invalid="ignore"):
        pos = finite & (k > 0)
        counts = {"missing_or_not_finite": int((~finite).sum()),
                  "density_not_positive": int((finite & (k <= 0)).sum()),
                  "speed_negative": int((pos & (v < 0)).sum()),
                  f"speed_above_{MAX_SPEED_KMH:g}_kmh": int((pos & (v > MAX_SPEED_KMH)).sum()),
                  f"density_above_{MAX_DENSITY_PER_LANE_VPKM:g}_vpkm_a_lane":
                      int((pos & (v >= 0) & (v <= MAX_SPEED_KMH) & (k > MAX_DENSITY_PER_LANE_VPKM * lanes)).sum())}
        ok = pos & (v >= 0) & (v <= MAX_SPEED_KMH) & (k <= MAX_DENSITY_PER_LANE_VPKM * lanes)
    return ok, {n: c for n, c in counts.items() if c}


def fit(density: np.ndarray, speed: np.ndarray, models=MODELS, cfg: FitConfig = FitConfig(), blocks=None,
        flow: np.ndarray | None = None) -> dict:
    """Fit every model to observations of density (veh/km) and speed (km/h); see the module doc.

    ``flow`` (veh/h, optional) is used by ``s3_joint`` only, whose objective has the flow
    residuals; without it (or where a row's flow is missing) flow is density x speed.

    ``blocks``: the bootstrap's resampling unit: one label per observation (day, station, time
    window), a block length in contiguous rows, or None for single rows. Rows with a missing
    or non-finite value, density <= 0, a negative speed or a value no road produces (speed above
    ``MAX_SPEED_KMH``, density above ``MAX_DENSITY_PER_LANE_VPKM`` a lane) are dropped and
    counted (``dropped``, ``warnings``)."""
    k = np.asarray(density, float)
    v = np.asarray(speed, float)
    if k.shape != v.shape:
        raise BadInput(f"density and speed differ in length ({len(k)} and {len(v)})")
    ok, dropped = _dropped(k, v, cfg.lanes)
    labels = _block_labels(blocks, len(k))
    if flow is not None:
        flow = np.asarray(flow, float)
        if flow.shape != k.shape:
            raise BadInput(f"flow and density differ in length ({len(flow)} and {len(k)})")
        flow = flow[ok]
    k, v = k[ok], v[ok]
    if labels is not None:
        labels = np.unique(labels[ok], return_inverse=True)[1].ravel() if len(k) else labels[ok]
    warnings = []
    if dropped:
        warnings.append(f"dropped {sum(dropped.values())} of {len(ok)} observations: "
                        + ", ".join(f"{c} {n.replace('_', ' ')}" for n, c in dropped.items()))
    if len(k) < 5:
        raise BadInput(f"too few observations with density > 0 and a speed to fit a fundamental diagram ({len(k)})")
    if (v > 0).sum() < 2 or np.ptp(k) == 0:
        raise BadInput(f"{len(k)} observations but {'fewer than two moving' if np.ptp(k) else 'all at one density'}: "
                       "no fundamental diagram to fit")
    unknown = [m for m in models if m not in PARAMS]
    if unknown:
        raise BadInput(f"unknown model {unknown[0]!r}: known models are {', '.join(MODELS)}")
    if cfg.physics == Physics():  # no ranges of the caller's own: the facility's
        fac, fac_how = facility_for(v, cfg.facility)
        cfg = replace(cfg, physics=FACILITIES[fac])
    else:
        fac, fac_how = cfg.physics.facility, "the caller's own ranges"
    w = bin_weights(k, cfg.bin_vpkm) if cfg.weighted else np.ones(len(k))
    sw = np.sqrt(w)
    grid = _Grid(k, cfg.bin_vpkm)
    n_all = np.bincount(grid.node, minlength=grid.G).astype(float)
    s_all = np.bincount(grid.node, v, minlength=grid.G)
    v_p95 = float(np.percentile(v, 95))
    nb = None if labels is None else int(labels.max()) + 1
    if nb is not None and nb < MIN_BLOCKS and cfg.n_boot > 0:
        warnings.append(f"only {nb} bootstrap blocks (at least {MIN_BLOCKS} needed): the bootstrap resamples single "
                        "observations instead, so its intervals ignore what the observations of a block share")
        labels = None
    boot = {"resamples": int(cfg.n_boot), "seed": int(cfg.seed),
            "unit": "rows" if labels is None else "blocks", "blocks": nb if labels is not None else int(len(k))}
    out = {"observations": int(len(k)), "density_range_vpkm": [float(k.min()), float(k.max())],
           "weighted": cfg.weighted, "bin_vpkm": cfg.bin_vpkm, "lanes": cfg.lanes, "max_jam_vpkm": cfg.jam_limit(),
           "dropped": dropped, "bootstrap": boot, "plausible": cfg.physics.ranges(cfg.lanes),
           "facility": {"name": fac, "how": fac_how}, "models": {}}
    fits = {}
    # S3 joint estimation (Cheng et al. 2021): sum of (v_hat - v)^2 + var(v) / var(q) (k v_hat - q)^2.
    # Per observation that is (1 + s k^2) (v_hat - v_j)^2 + a constant, with s = var(v) / var(q) and
    # v_j = (v + s k^2 q / k) / (1 + s k^2): a weighted fit to a speed pulled towards flow / density
    q = k * v if flow is None else np.where(np.isfinite(flow) & (flow >= 0), flow, k * v)
    wn = w / w.sum()
    var = lambda x: float(np.sum(wn * (x - np.sum(wn * x)) ** 2))  # noqa: E731
    s_joint = var(v) / var(q) if var(q) > 0 else 0.0
    m_rows = 1.0 + s_joint * k * k
    v_joint = (v + s_joint * k * q) / m_rows
    s_joint_all = np.bincount(grid.node, v_joint, minlength=grid.G)
    joint_models = [m for m in models if m == "s3_joint"]
    for model in models:
        x0, (lo, hi) = _start(model, k, v, cfg)
        joint = model in joint_models
        mult = 1.0 + s_joint * grid.k ** 2 if joint else None
        # the grid's fit is the full fit to within the node width; polishing on every row makes it exact
        g = _grid_fit(model, grid, n_all, s_joint_all if joint else s_all, x0, lo, hi, cfg.weighted, max_nfev=2000,
                      mult=mult)
        res = g if len(k) > POLISH_MAX_ROWS else \
            _lsq(model, k, v_joint if joint else v, sw * np.sqrt(m_rows) if joint else sw, g.x, lo, hi, max_nfev=200)
        p = res.x
        fits[model] = (p, lo, hi, mult)
        d = derived(model, p)
        resid = sw * (_speed(model, p, k) - v)
        r = {"params": dict(zip(PARAMS[model], map(float, p))), "converged": bool(res.success),
             "at_bounds": _on_bound(model, p, lo, hi), "rmse_speed_kmh": float(np.sqrt(np.mean(resid ** 2))),
             **{n: (None if x is None else float(x)) for n, x in d.items()}}
        if joint:
            r["objective"] = (f"speed and flow jointly (Cheng et al. 2021): squared speed residuals plus var(speed) / "
                              f"var(flow) = {s_joint:.4g} (h/km)^2 times squared flow residuals (k v_hat - q), "
                              f"flow {'as given' if flow is not None else 'taken as density x speed'}")
        r["branches"] = _branches(k, v, r["critical_density_vpkm"], r["free_flow_speed_kmh"] or v_p95, cfg.physics)
        why, extra, r["physical"] = _checks(model, r, k, v_p95, cfg)
        r["extrapolated"] = extra  # capacity_measured follows from it in _choose, with the data's branches
        r["why_not_best"] = why
        out["models"][model] = r
    # the bootstrap: every model refitted on the same resamples, each from its full fit
    samples = {m: [] for m in models}
    if cfg.n_boot > 0:
        for st in _resample_stats(grid, v, labels, cfg.n_boot, cfg.seed, v2=v_joint if joint_models else None):
            n_g, s_g = st[0], st[1]
            for model in models:
                p, lo, hi, mult = fits[model]
                sm = st[2] if model in joint_models else s_g
                samples[model].append(derived(model, _grid_fit(model, grid, n_g, sm, p, lo, hi, cfg.weighted,
                                                               mult=mult).x))
    for model in models:
        r, unc = out["models"][model], {}
        for name in ("free_flow_speed_kmh", "critical_density_vpkm", "capacity_vph", "jam_density_vpkm", "wave_speed_kmh"):
            if r[name] is None or len(samples[model]) < 2:
                unc[name] = None
                continue
            a = np.array([s[name] for s in samples[model]], float)
            unc[name] = {"std": float(a.std(ddof=1)), "ci95": [float(np.percentile(a, 2.5)), float(np.percentile(a, 97.5))]}
        r["uncertainty"] = unc
    cv = _held_out(models, fits, grid, v, labels, n_all, cfg, v_joint=v_joint if joint_models else None)
    for model in models:
        out["models"][model]["cv_rmse_speed_kmh"] = cv.get(model)
    out["selected_by"] = (f"held-out RMSE of speed, {CV_FOLDS} folds of {boot['unit']}" if cv else
                          "RMSE of speed (too few observations to hold any out)")
    _choose(out, k, v, cfg, warnings, q, flow is not None)
    return out


CV_FOLDS = 5


def _held_out(models, fits, grid, v, labels, n_all, cfg, v_joint=None) -> dict:
    """Each model's RMSE of speed on held-out folds of blocks (or rows), fitted on the rest.

    The best model is chosen by it, so a model with more parameters wins only if it predicts
    observations it was not fitted to better. Scored with the full data's weights."""
    n = len(v)
    if n < 4 * CV_FOLDS:
        return {}
    unit = labels if labels is not None else np.arange(n)
    fold = np.random.default_rng(cfg.seed + 1).permutation(int(unit.max()) + 1)[unit] % CV_FOLDS
    key = fold * grid.G + grid.node
    size = CV_FOLDS * grid.G
    cnt = np.bincount(key, minlength=size).reshape(CV_FOLDS, grid.G).astype(float)
    s1 = np.bincount(key, v, minlength=size).reshape(CV_FOLDS, grid.G)
    s2 = np.bincount(key, v * v, minlength=size).reshape(CV_FOLDS, grid.G)
    with np.errstate(divide="ignore", invalid="ignore"):
        w_obs = np.where(n_all > 0, grid.weights(n_all, cfg.weighted) / n_all, 0.0)
    # s3_joint is fitted to its pulled speeds (see fit), and scored like every model on the speeds
    sj1 = None if v_joint is None else np.bincount(key, v_joint, minlength=size).reshape(CV_FOLDS, grid.G)
    out = {}
    for model in models:
        p, lo, hi, mult = fits[model]
        a1 = sj1 if (model == "s3_joint" and sj1 is not None) else s1
        a_all = a1.sum(axis=0)
        sse = 0.0
        for f in range(CV_FOLDS):
            if not cnt[f].any():
                continue
            x = _grid_fit(model, grid, n_all - cnt[f], a_all - a1[f], p, lo, hi, cfg.weighted, mult=mult).x
            fk = _speed(model, x, grid.k)
            sse += float(np.sum(w_obs * (cnt[f] * fk * fk - 2 * fk * s1[f] + s2[f])))
        out[model] = float(np.sqrt(max(sse, 0.0) / n))
    return out


def _choose(out: dict, k: np.ndarray, v: np.ndarray, cfg: FitConfig, warnings: list[str], q: np.ndarray,
            q_measured: bool = True) -> None:
    """The best model, the branches the data cover, the spread across physical models, warnings."""
    ms = out["models"]
    good = [m for m in ms if not ms[m]["why_not_best"]]
    if good:
        out["best"] = min(good, key=lambda m: (ms[m]["cv_rmse_speed_kmh"] or ms[m]["rmse_speed_kmh"], m))
        lo, hi = cfg.physics.base_capacity_vphpl
        cap = ms[out["best"]]["capacity_vph"] / cfg.lanes
        if cfg.physics.facility == "road" and not lo <= cap <= hi:
            p95, p99 = (float(x) / cfg.lanes for x in np.percentile(q, [95, 99]))
            agree = (cap >= 0.95 * p95) if cap < lo else (cap <= 1.05 * p99)
            if agree:
                why = f"they agree, these lanes carry {'less' if cap < lo else 'more'} than a base freeway lane"
            elif cap < lo:
                why = "they are higher: the fitted curve's maximum is a mean, and these flows scatter above it"
            else:
                why = "they are lower: the capacity lies beyond the flows observed, check the lanes (--lanes) and the units"
            warnings.append(
                f"the best model's ({out['best']}) capacity {cap:,.0f} veh/h a lane is {'below' if cap < lo else 'above'} "
                f"the {lo:,.0f}-{hi:,.0f} of a base freeway lane (HCM); the 95th and 99th percentiles of "
                f"{'the observed flows' if q_measured else 'density x speed'} are {p95:,.0f} and {p99:,.0f} veh/h a lane: "
                + why)
    else:
        fac = cfg.physics.facility
        out["why_no_best"] = ("no model is physical and identified by the data (the ranges of "
                              f"{'any road' if fac == 'road' else 'a ' + fac + ' lane'}): ") + "; ".join(
            f"{m}: {', '.join(ms[m]['why_not_best'])}" for m in ms)
    conv = [m for m in ms if ms[m]["converged"]] or list(ms)
    if "best" in out:
        kc, vf = ms[out["best"]]["critical_density_vpkm"], ms[out["best"]]["free_flow_speed_kmh"]
        how = f"the best model's ({out['best']})"
    else:
        kc = float(np.median([ms[m]["critical_density_vpkm"] for m in conv]))
        vfs = [ms[m]["free_flow_speed_kmh"] for m in conv if ms[m]["free_flow_speed_kmh"] is not None]
        vf = float(np.median(vfs)) if vfs else float(np.percentile(v, 95))
        how = f"the median of the fitted models' ({', '.join(conv)})"
    b = _branches(k, v, kc, vf, cfg.physics)
    m_ = cfg.physics.branch_margin
    out["branches"] = {"free_flow": b["free_flow"], "congested": b["congested"], "critical_density_vpkm": kc,
                       "free_flow_observations": b["free_flow_observations"],
                       "congested_observations": b["congested_observations"],
                       "free_flow_speed_kmh": vf,
                       "how": f"a branch is covered by at least {b['needed']} observations below {1 - m_:g} x the critical "
                              f"density (free flow) or above {1 + m_:g} x it and slower than {1 - m_ / 2:g} x the free-flow "
                              f"speed (congested); critical density {kc:.4g} veh/km and free-flow speed {vf:.4g} km/h {how}"}
    # a missing branch makes every model's capacity a guess, whatever its own critical density says
    lost = ([] if b["congested"] else ["capacity_vph", "critical_density_vpkm", "jam_density_vpkm", "wave_speed_kmh"]) + \
        ([] if b["free_flow"] else ["free_flow_speed_kmh", "capacity_vph", "critical_density_vpkm"])
    for m in ms:
        ms[m]["extrapolated"] = sorted(set(ms[m]["extrapolated"]) | set(lost))
        ms[m]["capacity_measured"] = "capacity_vph" not in ms[m]["extrapolated"]
    if not b["congested"]:
        warnings.append(f"no congested branch ({b['congested_observations']} observations above {1 + m_:g} x {kc:.4g} "
                        "veh/km): capacity, critical density, jam density and wave speed are extrapolations, not measurements")
    if not b["free_flow"]:
        warnings.append(f"no free-flow branch ({b['free_flow_observations']} observations below {1 - m_:g} x {kc:.4g} "
                        "veh/km): free-flow speed, capacity and critical density are extrapolations, not measurements")
    def spread(names):
        sp = {"models": names}
        for key in ("capacity_vph", "critical_density_vpkm"):
            vals = [ms[m][key] for m in names]
            lo, hi = min(vals), max(vals)
            sp[key] = [lo, hi]
            sp[key.rsplit("_", 1)[0] + "_spread_pct"] = 100.0 * (hi - lo) / ((hi + lo) / 2)
        return sp

    # the choice of model moves capacity more than any one model's interval: say by how much
    phys = [m for m in ms if ms[m]["physical"] and ms[m]["converged"]]
    if phys:
        out["model_spread"] = spread(phys)
    if len(conv) > 1:
        out.setdefault("model_spread", {"models": []})["every_model"] = spread(conv)
    out["warnings"] = warnings


def curve(model: str, params: dict, k: np.ndarray) -> np.ndarray:
    """Speed (km/h) of a fitted model at densities k."""
    return _speed(model, np.array([params[n] for n in PARAMS[model]]), np.asarray(k, float))


WINDOW_COLUMNS = ("lane", "direction", "density_vpkm", "speed_kmh")


def read_windows(path: Path) -> pl.DataFrame:
    """A run's ``windows.parquet``, refused in one line where it is not a parquet file or lacks
    the columns a fit needs (``WINDOW_COLUMNS``)."""
    from polars.exceptions import PolarsError

    path = Path(path)
    try:
        w = pl.read_parquet(path)
    except (PolarsError, OSError) as e:
        raise BadInput(f"{path}: not a readable windows table ({str(e).splitlines()[0][:200]})") from None
    missing = [c for c in WINDOW_COLUMNS if c not in w.columns]
    if missing:
        raise BadInput(f"{path}: no column {', '.join(missing)}: not the windows of a `harpy run`")
    return w


def fit_windows(windows: pl.DataFrame, cfg: FitConfig = FitConfig(), models=MODELS,
                keys: tuple[str, ...] = ("all", "+1", "-1"), block_column: str = "t0_ns") -> dict:
    """Fit per direction and for both directions pooled, on the all-lane rows (lane 0) of a windows table
    (``keys``: which of the pooled ``all`` and the directions ``+1``, ``-1`` to fit).

    The run knows its lanes from the rows with lane > 0: each direction's physical ranges (and
    its jam density's hard limit, ``JAM_PER_LANE_VPKM`` a lane) scale with its lanes, the pooled
    fit's with the direction with the most. The bootstrap resamples whole time windows (every
    cell of a window together), since the cells of one window share its traffic; ``block_column``
    names what a window is (``harpy batch``'s pooled fits: one flight's window, ``block``)."""
    w = windows.filter((pl.col("lane") == 0) & (pl.col("density_vpkm") > 0))
    laned = windows.filter(pl.col("lane") > 0)
    lanes = dict(laned.group_by("direction").agg(pl.col("lane").n_unique()).iter_rows()) if len(laned) else {}
    out = {}
    for key, sub, d in (("all", w, None), ("+1", w.filter(pl.col("direction") == 1), 1),
                        ("-1", w.filter(pl.col("direction") == -1), -1)):
        if key not in keys:
            continue
        n_l = (max(lanes.values()) if d is None else lanes.get(d)) if lanes else None
        c = replace(cfg, lanes=float(n_l)) if n_l else cfg
        try:
            out[key] = fit(sub["density_vpkm"].to_numpy(), sub["speed_kmh"].to_numpy(), models=models, cfg=c,
                           blocks=sub[block_column].to_numpy() if block_column in sub.columns else None,
                           flow=sub["flow_vph"].to_numpy() if "flow_vph" in sub.columns else None)
            out[key]["bootstrap"]["by"] = "time windows" if out[key]["bootstrap"]["unit"] == "blocks" else "rows"
            if not n_l:
                out[key]["warnings"].append(f"the windows have no per-lane rows: the physical ranges assume {c.lanes:g} lane(s)")
        except BadInput as e:
            out[key] = {"error": str(e)}
    return out


def write_run(run_dir: Path, res: dict, windows: pl.DataFrame | None = None) -> list[Path]:
    """Write a run's ``fd.json`` (atomically) and its plots (``windows``: the run's windows table, if
    already read); returns the files written."""
    from .plots import plots

    run_dir = Path(run_dir)
    tmp = run_dir / ".fd.json.partial"
    tmp.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    tmp.replace(run_dir / "fd.json")
    return [run_dir / "fd.json", *plots(run_dir, res, windows)]


def fit_run(run_dir: Path) -> dict:
    """Fit the windows of a run with the four ``RUN_MODELS``, write ``fd.json`` and the plots;
    returns a short summary (``harpy fd DIR --write`` refits with every model)."""
    run_dir = Path(run_dir)
    windows = read_windows(run_dir / "windows.parquet")
    res = fit_windows(windows, models=RUN_MODELS)
    write_run(run_dir, res, windows)
    return summary(res)


def summary(res: dict) -> dict:
    """run.json's ``fd``: the pooled fit's best model and its figures, or why there is none."""
    a = res.get("all", {})
    if "best" not in a:
        return {"error": a.get("error") or a.get("why_no_best")}
    b = a["models"][a["best"]]
    return {"best": a["best"], "free_flow_speed_kmh": b["free_flow_speed_kmh"], "capacity_vph": b["capacity_vph"],
            "critical_density_vpkm": b["critical_density_vpkm"]}


# cells that mean "no value" in the tables people export
NA_CELLS = ("", "NA", "N/A", "n/a", "na", "NaN", "nan", "NAN", "null", "NULL", "None", "none", "-", "--", "?", ".")
SPEED_UNITS = {"kmh": 1.0, "mph": KMH_PER_MPH, "ms": 3.6}
DENSITY_UNITS = {"vpkm": 1.0, "vpmi": 1.0 / KM_PER_MI}


@dataclass
class Table:
    """A table read for fitting: ``df`` has density_vpkm, speed_kmh, flow_vph (and ``block`` where
    asked), converted to km/h and veh/km; ``notes`` says what was dropped, derived or converted."""

    df: pl.DataFrame
    notes: list[str]
    columns: dict
    speed_derived: bool


def _is_number(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return tok.strip() in NA_CELLS


def _raw(p: Path, columns: list[str] | None = None, n_rows: int | None = None, numeric=()) -> pl.DataFrame:
    """The ``columns`` (default all) of a parquet file as stored, or of a text table as text
    (separator sniffed); ``n_rows`` reads only the first rows (to learn the columns)."""
    from polars.exceptions import PolarsError

    if p.suffix.lower() in (".parquet", ".pq"):
        try:
            return pl.read_parquet(p, columns=columns, n_rows=n_rows)
        except (PolarsError, OSError) as e:
            raise BadInput(f"{p}: not a readable parquet file ({str(e).splitlines()[0][:200]})") from None
    data = p.read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    lines = [ln for ln in data[:65536].decode("utf-8", "replace").split("\n") if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise BadInput(f"{p}: empty: no rows")
    first = lines[0]
    counts = {sep: first.count(sep) for sep in (",", ";", "\t", "|")}
    sep = max(counts, key=counts.get) if max(counts.values()) else None
    if sep is None:
        df = _whitespace(p, data, header=not all(_is_number(t) for t in first.split()))
        return df.select(columns) if columns else df.head(n_rows) if n_rows else df
    header = not all(_is_number(t) for t in first.split(sep))
    body = lines[1] if header and len(lines) > 1 else lines[0]
    # 1,5;2,25: a decimal comma beside semicolons
    comma = sep == ";" and bool(re.search(r"\d,\d", body))
    try:
        # by position, since a file without a header has no names (polars calls them column_1...)
        idx = None if columns is None else [int(c) - 1 for c in columns] if not header else None
        kw = dict(separator=sep, has_header=header, infer_schema=False, null_values=list(NA_CELLS),
                  truncate_ragged_lines=True, decimal_comma=comma, comment_prefix="#", encoding="utf8-lossy",
                  columns=idx if idx is not None else columns, n_rows=n_rows)
        df = None
        if numeric and not comma:
            # numbers straight from the file (a third of the memory); text only where a cell is not one
            names = {c: (f"column_{int(c)}" if not header else c) for c in numeric}
            try:
                df = pl.read_csv(data, **kw, schema_overrides={names[c]: pl.Float64 for c in numeric})
            except PolarsError:
                df = None
        if df is None:
            df = pl.read_csv(data, **kw)
    except PolarsError as e:
        raise BadInput(f"{p}: not a readable table ({str(e).splitlines()[0][:200]})") from None
    if not header:
        df = df.rename(dict(zip(df.columns, columns or [str(i + 1) for i in range(len(df.columns))])))
    if comma:
        df = df.with_columns(pl.all().str.replace(",", ".", literal=True))
    return df


def _whitespace(p: Path, data: bytes, header: bool) -> pl.DataFrame:
    """Whitespace-aligned columns (GA400): runs of spaces and tabs are one separator."""
    lines = pl.read_csv(data, separator="\x1f", has_header=False, infer_schema=False, quote_char=None,
                        comment_prefix="#", encoding="utf8-lossy", new_columns=["line"])
    toks = (lines.lazy().select(pl.col("line").str.strip_chars().str.replace_all(r"[ \t]+", " ").str.split(" "))
            .filter(pl.col("line").list.len() > 0).collect())
    if not len(toks):
        raise BadInput(f"{p}: empty: no rows")
    names = toks["line"][0].to_list() if header else [str(i + 1) for i in range(toks["line"].list.len().max())]
    body = toks.slice(1) if header else toks
    if len(set(names)) != len(names):
        raise BadInput(f"{p}: repeated column names in the header: {' '.join(names)}")
    return body.select([pl.col("line").list.get(i, null_on_oob=True).alias(n) for i, n in enumerate(names)]) \
        .with_columns(pl.all().replace(list(NA_CELLS), None))


def _numbers(df: pl.DataFrame, name: str, path: Path, header: int, notes: list[str]) -> np.ndarray:
    """A column as float64, NaN where a cell is empty or not a number (counted in ``notes``)."""
    s = df[name]
    bad = None
    if s.dtype == pl.String:
        t = s.str.strip_chars()
        x = t.cast(pl.Float64, strict=False)
        bad = x.is_null() & t.is_not_null() & ~t.is_in(list(NA_CELLS))
    elif s.dtype.is_numeric():
        x = s.cast(pl.Float64)
    else:
        raise BadInput(f"{path}: column {name!r} holds {s.dtype}, not numbers")
    missing = int(x.is_null().sum())
    if missing:
        n_bad = int(bad.sum()) if bad is not None else 0
        msg = f"column {name!r}: {missing} of {len(x)} cells empty or not a number"
        if n_bad:
            i = int(bad.arg_max())
            where = f"row {i + 1}" if path.suffix.lower() in (".parquet", ".pq") else f"line {i + 1 + header}"
            msg += f" (first non-number: {where}: {str(s[i])[:40]!r})"
        notes.append(msg)
    return x.to_numpy().astype(float)


def load_table(path: str, flow: str | None = None, density: str | None = None, speed: str | None = None, *,
               speed_unit: str = "kmh", density_unit: str = "vpkm", block: str | None = None) -> Table:
    """A table of flow (veh/h), density and speed from CSV, semicolon or tab separated or
    whitespace-aligned text, or parquet; columns by name (any case) or 1-based index; only the
    columns used must hold numbers. ``speed_unit`` kmh, mph or ms and ``density_unit`` vpkm or
    vpmi convert on input; with no speed column, speed is flow / density, and said so.

    >>> import tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "t.csv"); _ = open(p, "w").write("q;k;v\\n1000;10;100\\n2000;n/a;80\\n")
    >>> t = load_table(p, "q", "k", "v")
    >>> t.df["density_vpkm"].to_list()[0], t.notes
    (10.0, ["column 'k': 1 of 2 cells empty or not a number"])
    """
    p = Path(path)
    if speed_unit not in SPEED_UNITS:
        raise BadInput(f"speed unit {speed_unit!r}: known units are {', '.join(SPEED_UNITS)}")
    if density_unit not in DENSITY_UNITS:
        raise BadInput(f"density unit {density_unit!r}: known units are {', '.join(DENSITY_UNITS)}")
    names = _raw(p, n_rows=100).columns
    header = int(not all(c.isdigit() for c in names))

    def col(spec, fallbacks):
        if spec is None:
            for f in fallbacks:
                for c in names:
                    if c.strip().lower() == f:
                        return c
            return None
        if spec in names:
            return spec
        for c in names:
            if c.strip().lower() == spec.strip().lower():
                return c
        if spec.isdigit() and 1 <= int(spec) <= len(names):
            return names[int(spec) - 1]
        raise BadInput(f"{p}: no column {spec!r}; columns: {', '.join(names)}")

    fc = col(flow, ("flow", "flow_vph", "q", "volume"))
    dc = col(density, ("density", "density_vpkm", "k"))
    sc = col(speed, ("speed", "speed_kmh", "v"))
    if dc is None or (sc is None and fc is None):
        raise BadInput(f"{p}: give --density and --speed (or --flow) columns; columns: {', '.join(names)}")
    bc = col(block, ()) if block is not None else None
    # only the columns used are read in full: a wide table costs what its three columns cost
    df = _raw(p, columns=list(dict.fromkeys(c for c in (fc, dc, sc, bc) if c is not None)),
              numeric=[c for c in (fc, dc, sc) if c is not None and c != bc])
    if len(df) == 0:
        raise BadInput(f"{p}: no rows")
    notes: list[str] = []
    k = _numbers(df, dc, p, header, notes) * DENSITY_UNITS[density_unit]
    q = _numbers(df, fc, p, header, notes) if fc is not None else None
    if sc is not None:
        v = _numbers(df, sc, p, header, notes) * SPEED_UNITS[speed_unit]
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            v = q / k
        notes.append(f"no speed column: speed derived as flow / density ({fc!r} / {dc!r})")
    if q is None:
        q = k * v
    cols = {"density_vpkm": k, "speed_kmh": v, "flow_vph": q}
    if block is not None:
        cols["block"] = df[bc].cast(pl.String).fill_null("")
    for name, unit, table in (("speed", speed_unit, "km/h"), ("density", density_unit, "veh/km")):
        if unit not in ("kmh", "vpkm"):
            notes.append(f"{name} converted from {unit} to {table}")
    return Table(pl.DataFrame(cols), notes, {"flow": fc, "density": dc, "speed": sc, "block": block},
                 speed_derived=sc is None)


def read_table(path: str, flow: str | None, density: str | None, speed: str | None) -> pl.DataFrame:
    """The density_vpkm, speed_kmh and flow_vph of a table, as ``load_table`` reads them."""
    return load_table(path, flow, density, speed).df


def units_check(density_vpkm, speed_kmh, flow_vph=None, lanes: float = 1.0) -> list[str]:
    """Warnings where a table's values look like mi/h and veh/mi rather than km/h and veh/km.

    Two tells: flow / (density x speed) near 1.61 or 0.62 (one of the two in US units), and
    free-flow speeds of 45-85 on a road carrying 1,200 veh/h a lane or more (a freeway's speeds
    in mi/h; in km/h a slow road at freeway volumes)."""
    k, v = np.asarray(density_vpkm, float), np.asarray(speed_kmh, float)
    ok = np.isfinite(k) & np.isfinite(v) & (k > 0) & (v > 0)
    out = []
    if ok.sum() < 5:
        return out
    if flow_vph is not None:
        q = np.asarray(flow_vph, float)
        good = ok & np.isfinite(q) & (q > 0)
        if good.sum() >= 5:
            r = float(np.median(q[good] / (k[good] * v[good])))
            if 1.45 <= r <= 1.8:
                out.append(f"flow / (density x speed) is {r:.2f}: the speeds look like mi/h beside densities in veh/km "
                           "(give --speed-unit mph)")
            elif 0.55 <= r <= 0.7:
                out.append(f"flow / (density x speed) is {r:.2f}: the densities look like veh/mi beside speeds in km/h "
                           "(give --density-unit vpmi)")
            elif not 0.8 <= r <= 1.25:
                out.append(f"flow / (density x speed) is {r:.2f}, not 1: check the columns and their units")
    v95 = float(np.percentile(v[ok], 95))
    qmax = float(np.percentile(k[ok] * v[ok] if flow_vph is None else np.asarray(flow_vph, float)[ok], 99)) / lanes
    if 45 <= v95 <= 85 and qmax >= 1200:
        out.append(f"these look like mph and veh/mi: free-flow speeds near {v95:.0f} on a road carrying {qmax:.0f} veh/h "
                   "a lane are a freeway's in mi/h (in km/h, a slow road at freeway volumes); give --units us to convert, "
                   "or --units si if they are km/h and veh/km")
    k99 = float(np.percentile(k[ok], 99)) / lanes
    if k99 > 200:
        out.append(f"densities up to {k99:.0f} veh/km a lane are denser than a standing queue: veh/mi, or several lanes "
                   "(give --units us or --lanes)")
    return out


_SECTION_TITLES = {"table": "", "all": "both directions", "+1": "direction +1", "-1": "direction -1"}


def _cell(r: dict, key: str, fmt: str) -> str:
    x = r.get(key)
    if x is None:
        return "-"
    s = format(x, fmt)
    u = (r.get("uncertainty") or {}).get(key)
    if u:
        s += f" [{format(u['ci95'][0], fmt)}, {format(u['ci95'][1], fmt)}]"
    return s + ("~" if key in r.get("extrapolated", ()) else "")


def render(res: dict, source: str) -> str:
    """The terminal's table of ``harpy fd``: one block per fit (a table, or a run's directions)."""
    L = []
    for key, r in res.items():
        title = f"{source}" + (f", {_SECTION_TITLES.get(key, key)}" if _SECTION_TITLES.get(key, key) else "")
        if "error" in r:
            L.append(f"{title}: {r['error']}")
            continue
        b = r["bootstrap"]
        boot = ("no bootstrap" if not b["resamples"] else
                f"bootstrap {b['resamples']} resamples of {b['blocks']:,} {'blocks' if b['unit'] == 'blocks' else 'rows'}")
        lo, hi = r["density_range_vpkm"]
        L.append(f"{title}: {r['observations']:,} observations, density {lo:.1f}-{hi:.1f} veh/km, {r['lanes']:g} lane(s); "
                 f"{'weighted least squares (Qu et al. 2015)' if r['weighted'] else 'plain least squares'}; {boot}")
        fac = r.get("facility")
        if fac:
            pl_ = r["plausible"]
            L.append(f"  facility: {fac['name']} ({fac['how']}); plausible capacity {pl_['capacity_vph'][0]:,.0f}-"
                     f"{pl_['capacity_vph'][1]:,.0f} veh/h, free flow {pl_['free_flow_speed_kmh'][0]:g}-"
                     f"{pl_['free_flow_speed_kmh'][1]:g} km/h")
        br = r["branches"]
        yes = lambda f, n: f"{'yes' if f else 'NO'} ({n:,})"  # noqa: E731
        L.append(f"  branches: free flow {yes(br['free_flow'], br['free_flow_observations'])}, congested "
                 f"{yes(br['congested'], br['congested_observations'])} at a critical density of "
                 f"{br['critical_density_vpkm']:.1f} veh/km")
        head = ("model", "free-flow km/h", "crit. density veh/km", "capacity veh/h", "jam veh/km", "wave km/h", "rmse km/h",
                "held-out")
        rows = []
        order = sorted(r["models"], key=lambda m: (m != r.get("best"), r["models"][m]["rmse_speed_kmh"]))
        for m in order:
            x = r["models"][m]
            rows.append((m + (" (best)" if m == r.get("best") else ""), _cell(x, "free_flow_speed_kmh", ".1f"),
                         _cell(x, "critical_density_vpkm", ".1f"), _cell(x, "capacity_vph", ",.0f"),
                         _cell(x, "jam_density_vpkm", ".1f"), _cell(x, "wave_speed_kmh", ".1f"),
                         f"{x['rmse_speed_kmh']:.2f}",
                         "-" if x.get("cv_rmse_speed_kmh") is None else f"{x['cv_rmse_speed_kmh']:.2f}"))
        widths = [max(len(str(c[i])) for c in [head] + rows) for i in range(len(head))]
        for c in [head] + rows:
            L.append("  " + "  ".join(str(v).ljust(w) for v, w in zip(c, widths)).rstrip())
        L.append(f"  [95% bootstrap interval]; ~ an extrapolation beyond the data, not a measurement; best by "
                 f"{r.get('selected_by', 'RMSE of speed')}")
        for sp, what in ((r.get("model_spread"), "the physical models"),
                         ((r.get("model_spread") or {}).get("every_model"), "every fitted model")):
            if sp and sp.get("models"):
                L.append(f"  across {what} ({', '.join(sp['models'])}): capacity {sp['capacity_vph'][0]:,.0f}-"
                         f"{sp['capacity_vph'][1]:,.0f} veh/h ({sp['capacity_spread_pct']:.1f}%), critical density "
                         f"{sp['critical_density_vpkm'][0]:.1f}-{sp['critical_density_vpkm'][1]:.1f} veh/km "
                         f"({sp['critical_density_spread_pct']:.1f}%)")
        if "best" not in r:
            L.append(f"  no best model: none is physical as {'any road' if not fac or fac['name'] == 'road' else 'a ' + fac['name'] + ' lane'} "
                     "and identified by the data")
        for m in order:
            if r["models"][m]["why_not_best"]:
                L.append(f"  not best, {m}: " + "; ".join(r["models"][m]["why_not_best"]))
        for n in r.get("notes", []):
            L.append(f"  note: {n}")
        for w in r.get("warnings", []):
            L.append(f"  warning: {w}")
    return "\n".join(L)

"""Fundamental-diagram fits: synthetic truth recovered, the real benchmark data fitted physically."""

import numpy as np
import pytest

from harpy.fd import MODELS, FitConfig, curve, derived, fit, read_table

from .conftest import SHARED

GA400 = SHARED / "data" / "fd" / "ga400" / "GA400.txt"
S3DATA = SHARED / "data" / "fd" / "s3-cheng2021" / "input_data.csv"


def synthetic(model, params, n=600, seed=0, noise=3.0):
    rng = np.random.default_rng(seed)
    # many free-flow points, few congested ones, as on a real road
    k = np.concatenate([rng.uniform(2, 25, int(n * 0.8)), rng.uniform(25, 120, n - int(n * 0.8))])
    v = curve(model, params, k) + rng.normal(0, noise, n)
    return k, np.maximum(v, 0.5)


@pytest.mark.parametrize("model,params", [
    ("greenshields", {"vf": 110.0, "kj": 140.0}),
    ("triangular", {"vf": 105.0, "w": 18.0, "kj": 140.0}),
    ("underwood", {"vf": 120.0, "kc": 40.0}),
    ("s3", {"vf": 105.0, "kc": 30.0, "m": 2.5}),
])
def test_recovers_known_parameters(model, params):
    k, v = synthetic(model, params)
    res = fit(k, v, models=(model,), cfg=FitConfig(n_boot=30))["models"][model]
    assert res["converged"]
    true = derived(model, np.array(list(params.values())))
    for key in ("free_flow_speed_kmh", "critical_density_vpkm", "capacity_vph"):
        assert res[key] == pytest.approx(true[key], rel=0.08), key
        ci = res["uncertainty"][key]["ci95"]
        assert ci[0] <= res[key] <= ci[1]


def _physical(r):
    assert r["converged"]
    assert 40 < r["free_flow_speed_kmh"] < 160
    assert 5 < r["critical_density_vpkm"] < 80
    assert 800 < r["capacity_vph"] < 3000  # per lane
    if r["jam_density_vpkm"] is not None:
        assert r["jam_density_vpkm"] > r["critical_density_vpkm"]


@pytest.mark.skipif(not GA400.exists(), reason="../shared/data/fd/ga400 is absent")
def test_ga400_every_model_converges_to_physical_values_and_weighting_lifts_the_congested_branch():
    t = read_table(str(GA400), "1", "2", "3")
    k, v = t["density_vpkm"].to_numpy(), t["speed_kmh"].to_numpy()
    wls = fit(k, v, cfg=FitConfig(n_boot=5))
    ols = fit(k, v, cfg=FitConfig(weighted=False, n_boot=5))
    for m in MODELS:
        _physical(wls["models"][m])
    # Qu et al. (2015): least squares is dominated by the free-flow majority and misses the congested
    # regime; the density-bin weights bring the fitted speeds at high density back to the data
    for kk in (50.0, 70.0, 90.0):
        band = (k > kk - 5) & (k < kk + 5)
        emp = v[band].mean()
        e_w = abs(curve("s3", wls["models"]["s3"]["params"], np.array([kk]))[0] - emp)
        e_o = abs(curve("s3", ols["models"]["s3"]["params"], np.array([kk]))[0] - emp)
        assert e_w < e_o, (kk, e_w, e_o)


@pytest.mark.skipif(not S3DATA.exists(), reason="../shared/data/fd/s3-cheng2021 is absent")
def test_s3_paper_data_fits_physically_with_named_columns():
    t = read_table(str(S3DATA), "Flow", "Density", "Speed")
    res = fit(t["density_vpkm"].to_numpy(), t["speed_kmh"].to_numpy(), cfg=FitConfig(n_boot=5))
    for m in MODELS:
        _physical(res["models"][m])
    assert res["best"] in MODELS


def test_read_table_refuses_unknown_columns(tmp_path):
    from streams.errors import BadInput

    p = tmp_path / "t.csv"
    p.write_text("q,k,v\n1000,10,100\n2000,25,80\n")
    t = read_table(str(p), "q", "k", "v")
    assert t["speed_kmh"].to_list() == [100.0, 80.0]
    with pytest.raises(BadInput, match="no column 'speed'"):
        read_table(str(p), "q", "k", "speed")

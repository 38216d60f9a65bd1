"""The second, independent data generator (`tapeid.generator2`, issue 6 item 3): layout, physics, determinism.

The generator shares no code with the rest of tapeid; neither does this test (its datasets are written by
``generator2_files`` and read here from the format contract).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tomllib
from generator2_files import make_dataset, make_scenario

from tapeid.generator2 import (
    LIBRARY_RANGES,
    N_SAMPLES,
    N_STEADY,
    OPERATING_RANGES,
    OUTSIDE_RANGES,
    RANGES,
    TABLE_II,
    THICKNESSES,
    random_case,
    random_scenario,
    simulate_dataset,
)

REQUIRED = ("t", "u1", "u2", "omega1", "omega2", "T")
FS = 500.0


def load(folder: Path):
    with open(folder / "dataset.toml", "rb") as fh:
        meta = tomllib.load(fh)
    runs = []
    for entry in meta["run"]:
        path = folder / entry["file"]
        header = path.read_text().splitlines()[0].split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1)
        runs.append((entry, {c: data[:, i] for i, c in enumerate(header)}))
    return meta, runs


def frf_to_tension(runs, output="T"):
    """u -> T (two channels; or u -> ``output``) by the injected noise as instrument:
    G = (sum Y D^H)(sum U D^H)^-1."""
    f = np.fft.rfftfreq(N_SAMPLES, 1 / FS)
    w = np.hanning(N_SAMPLES)
    YD = np.zeros((len(f), 1, 2), complex)
    UD = np.zeros((len(f), 2, 2), complex)
    for _, c in runs:
        F = lambda x: np.fft.rfft(w * (x - x.mean()))  # noqa: E731
        Dm = np.stack([F(c["d1"]), F(c["d2"])], axis=1)[:, None, :].conj()
        Um = np.stack([F(c["u1"]), F(c["u2"])], axis=1)[:, :, None]
        YD += F(c[output])[:, None, None] * Dm
        UD += Um * Dm
    G = np.einsum("fij,fjk->fik", YD, _inv(UD))
    return f, G[:, 0, :]


def _inv(A):
    out = np.zeros_like(A)
    out[1:] = np.linalg.inv(A[1:])
    return out


def model_tension_response(f, r1=13e-3, r2=19e-3, K=None):
    """u1 -> T and u2 -> T of the paper's linear model, eqs. (14)-(16), at Table II (or with spring
    constant ``K``): shape (len(f), 2)."""
    p = dict(TABLE_II, **({} if K is None else {"K": K}))
    KJ = p["density"] * p["width"] * math.pi / 2
    J1 = p["J_m"] + KJ * (r1**4 - p["r_inner"] ** 4)
    J2 = p["J_m"] + KJ * (r2**4 - p["r_inner"] ** 4)
    K, D, b, Kt = p["K"], p["D"], p["beta"], p["Kt"]
    A = np.array([[-D * (r2**2 / J2 + r1**2 / J1), -r1 * K + D * b * r1 / J1, r2 * K - D * b * r2 / J2],
                  [r1 / J1, -b / J1, 0], [-r2 / J2, 0, -b / J2]])
    B = np.array([[-r1 * Kt * D / J1, r2 * Kt * D / J2], [Kt / J1, 0], [0, Kt / J2]])
    return np.array([np.linalg.solve(2j * np.pi * fi * np.eye(3) - A, B)[0] for fi in f])


def model_tension_peak(K=None):
    f = np.linspace(5, 100, 4000)
    return f[np.argmax(np.abs(model_tension_response(f, K=K)[:, 0]))]


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    folder = tmp_path_factory.mktemp("g2") / "nominal"
    truth = make_dataset(folder, None, seed=11, runs=20)
    return folder, truth, load(folder)


@pytest.fixture(scope="module")
def delayed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("g2") / "delay"
    truth = make_dataset(folder, {"transport_delay": {"tau": 0.008}}, seed=12, runs=20)
    return folder, truth, load(folder)


def test_layout_follows_the_contract(nominal):
    folder, truth, (meta, runs) = nominal
    assert meta["format"] == "tapeid-dataset/1"
    assert isinstance(meta["name"], str) and meta["name"]
    assert meta["sample_rate_hz"] == FS
    assert "truth" not in meta
    assert truth == {"effect": "none", "params": {}, "effects": {}, "best": "none", "seed": 11}
    for key in ("density", "modulus", "thickness", "width", "span", "K", "D", "r_inner", "r_outer",
                "J_m", "Kt", "beta"):
        assert meta["plant"][key] == TABLE_II[key]
    assert meta["operating_point"] == {"speed": 5.0, "tension": 0.28}
    assert len(runs) == 20 and sorted(p.name for p in folder.iterdir()) == sorted(
        ["dataset.toml"] + [f"run-{i:02d}.csv" for i in range(20)])
    for entry, c in runs:
        assert entry["kind"] == "noise_injection"
        assert all(k in c for k in REQUIRED + ("d1", "d2"))
        assert len(c["t"]) == N_SAMPLES
        assert np.allclose(np.diff(c["t"]), 1 / FS, rtol=0, atol=1e-12) and c["t"][0] == 0.0
        assert entry["r1"] == c["r1"][0] and entry["r2"] == c["r2"][0]
        assert abs(c["r1"][N_SAMPLES // 2] - 13e-3) < 2e-4 and abs(c["r2"][N_SAMPLES // 2] - 19e-3) < 2e-4
        V = 0.5 * (c["r1"] * c["omega1"] + c["r2"] * c["omega2"])
        assert np.allclose(V, c["V"]) and abs(V.mean() - 5.0) < 0.02
    T = np.concatenate([c["T"] for _, c in runs])
    assert abs(T.mean() - 0.28) < 0.005
    assert 0.20 * 0.28 < 6 * T.std() < 0.40 * 0.28  # about +-20 % (3 sigma) of 0.28 N
    assert T.min() > 0.2 and T.max() < 0.4


def test_nominal_tension_resonance_matches_the_model(nominal):
    _, _, (_, runs) = nominal
    f, G = frf_to_tension(runs)
    band = (f > 15) & (f < 90)
    f_model = model_tension_peak()
    assert 44.0 < f_model < 49.0
    for ch in (0, 1):
        mag = np.abs(G[band, ch])
        smooth = np.convolve(mag, np.ones(5) / 5, mode="same")
        f_peak = f[band][np.argmax(smooth)]
        print(f"u{ch + 1}->T peak {f_peak:.2f} Hz, model {f_model:.2f} Hz")
        assert abs(f_peak - f_model) < 2.5
    # the whole u -> T response, magnitude and phase, against the linear model (with the 1 ms of
    # the zero-order hold), 5..80 Hz
    sel = (f > 5) & (f < 80)
    H = model_tension_response(f[sel]) * np.exp(-2j * np.pi * f[sel] * 0.5 / FS)[:, None]
    ratio = G[sel] / H
    err_mag = np.median(np.abs(np.abs(ratio) - 1), axis=0)
    err_deg = np.median(np.abs(np.degrees(np.angle(ratio))), axis=0)
    print(f"median |G/H| error {err_mag}, phase error {err_deg} deg")
    assert np.all(err_mag < 0.05) and np.all(err_deg < 4.0)


def test_transport_delay_steepens_the_tension_phase(nominal, delayed):
    _, _, (_, nom) = nominal
    _, truth, (_, dly) = delayed
    f, G0 = frf_to_tension(nom)
    _, G1 = frf_to_tension(dly)
    band = (f > 5) & (f < 100)
    dphi = np.unwrap(np.angle(G1[band, 0] / G0[band, 0]))
    slope = np.polyfit(2 * np.pi * f[band], dphi, 1)[0]
    print(f"delay estimated {-slope * 1e3:.2f} ms, truth {truth['effects']['transport_delay']['tau'] * 1e3} ms")
    assert truth["best"] == "transport_delay"
    assert abs(-slope - 0.008) < 0.1 * 0.008


@pytest.mark.parametrize("reel", [2])
def test_eccentricity_line_at_the_reel_rotation_frequency(tmp_path, reel):
    n = N_STEADY // 4  # a quarter of the default length, to keep the test fast
    make_dataset(tmp_path, {"reel_eccentricity": {"reel": reel, "e": 3e-6}}, seed=5, runs=0, steady=True,
                 steady_samples=n)
    meta, runs = load(tmp_path)
    (entry, c), = runs
    assert entry["kind"] == "steady" and len(c["t"]) == n and np.all(c["d1"] == 0)
    assert np.all(c["T"] > 0.2) and np.all(c["T"] < 0.4)
    for start in (0, 512):  # three windows: the line moves as the radius changes
        seg = slice(start, start + 512)
        T = c["T"][seg] - c["T"][seg].mean()
        spec = np.abs(np.fft.rfft(np.hanning(512) * T))
        f = np.fft.rfftfreq(512, 1 / FS)
        band = (f > 25) & (f < 100)
        r = c[f"r{reel}"][start + 256]
        f_line = 5.0 / (2 * np.pi * r)
        f_peak = f[band][np.argmax(spec[band])]
        ratio = spec[band].max() / np.median(spec[band])
        print(f"window {start}: line {f_peak:.2f} Hz expected {f_line:.2f} Hz, peak/median {ratio:.1f}")
        other = c[f"r{3 - reel}"][start + 256]
        at_other = spec[np.argmin(np.abs(f - 5.0 / (2 * np.pi * other)))]
        assert abs(f_peak - f_line) < 1.5
        assert ratio > 10
        assert at_other < 0.1 * spec[band].max()  # the round reel makes no line


def test_tension_stays_in_range_with_all_effects_at_their_largest(tmp_path):
    worst = {n: {k: hi for k, (lo, hi) in pr.items()} for n, pr in RANGES.items()}
    worst["reel_eccentricity"]["reel"] = 2
    worst["air_entrainment"]["K_eff"] = RANGES["air_entrainment"]["K_eff"][0]
    truth = make_dataset(tmp_path, worst, seed=3, runs=2)
    assert set(truth["effects"]) == set(RANGES)
    _, runs = load(tmp_path)
    for _, c in runs:
        assert np.all(c["T"] > 0.15) and np.all(c["T"] < 0.45)
        assert abs(c["V"].mean() - 5.0) < 0.05


def test_same_seed_same_files_and_random_case(tmp_path, delayed):
    folder, truth, _ = delayed
    again = make_dataset(tmp_path / "again", {"transport_delay": {"tau": 0.008}}, seed=12, runs=20)
    assert again == truth
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted(p.name for p in (tmp_path / "again").iterdir())
    for name in names:
        assert (tmp_path / "again" / name).read_bytes() == (folder / name).read_bytes()
    rng1, rng2 = np.random.default_rng(4), np.random.default_rng(4)
    cases = [random_case(rng1) for _ in range(200)]
    assert cases == [random_case(rng2) for _ in range(200)]
    names = {n for n, _ in cases}
    assert names == {"none"} | set(RANGES)
    for n, p in cases:
        for k, v in p.items():
            if n == "torque_mismatch":
                lo, hi = RANGES[n]["ratio"]
                assert lo <= v <= hi or 2 - hi <= v <= 2 - lo
            elif k == "reel":
                assert v in (1, 2)
            else:
                lo, hi = RANGES[n][k]
                assert lo <= v <= hi
    with pytest.raises(ValueError):
        make_dataset(tmp_path / "c", {"no_such_effect": {}}, seed=1, runs=1)


def _dataset(tmp_path_factory, label, effects, seed=11, **kwargs):
    folder = tmp_path_factory.mktemp("g2") / label
    truth = make_dataset(folder, effects, seed=seed, runs=20, **kwargs)
    return folder, truth, load(folder)


@pytest.fixture(scope="module")
def measured_late(tmp_path_factory):
    return _dataset(tmp_path_factory, "mdelay", {"measurement_delay": {"tau": 0.005}})


def _phase_slope(G, G0, f, lo, hi, ch):
    """Slope [s] of -angle(G/G0) against omega on lo..hi Hz (a delay's tau)."""
    band = (f > lo) & (f < hi)
    return -np.polyfit(2 * np.pi * f[band], np.unwrap(np.angle(G[band, ch] / G0[band, ch])), 1)[0]


def test_measurement_delay_steepens_the_T_phase_only(nominal, measured_late, delayed):
    """measurement_delay 5 ms: both u->T phases fall by omega tau (slope 5 ms +- 10 %, 5-100 Hz);
    the u->V phases do not (slope within 1.5 ms of 0 on 3-25 Hz, where V is clean); the transport
    delay of 8 ms, by contrast, delays V as well (its u->V slope within 25 % of 8 ms)."""
    _, _, (_, nom) = nominal
    _, truth, (_, late) = measured_late
    _, _, (_, dly) = delayed
    assert truth["best"] == "measurement_delay" and truth["params"] == {"tau": 0.005}
    f, GT0 = frf_to_tension(nom)
    _, GT = frf_to_tension(late)
    _, GV0 = frf_to_tension(nom, "V")
    _, GV = frf_to_tension(late, "V")
    _, GV_dly = frf_to_tension(dly, "V")
    for ch in (0, 1):
        slope_T = _phase_slope(GT, GT0, f, 5, 100, ch)
        slope_V = _phase_slope(GV, GV0, f, 3, 25, ch)
        slope_V_dly = _phase_slope(GV_dly, GV0, f, 3, 25, ch)
        print(f"u{ch + 1}: T slope {slope_T * 1e3:.2f} ms, V slope {slope_V * 1e3:.2f} ms; "
              f"transport delay V slope {slope_V_dly * 1e3:.2f} ms")
        assert abs(slope_T - 0.005) < 0.1 * 0.005
        assert abs(slope_V) < 1.5e-3
        assert abs(slope_V_dly - 0.008) < 0.25 * 0.008


def _smooth(x, n=3):
    return np.convolve(x, np.ones(n) / n, mode="same")


def test_load_cell_resonance_peaks_on_T_not_on_V(nominal, tmp_path_factory):
    """load_cell_resonance at 80 Hz, zeta 0.1: |u->T| over the nominal's peaks at 80 +- 3 Hz (on
    40-130 Hz) by 1/(2 zeta) = 5 (+-30 %) with -90 +- 15 deg of phase there; the u->V responses
    near 80 Hz stay the nominal's (median ratio 0.8-1.25 within +-10 Hz)."""
    _, _, (_, nom) = nominal
    _, truth, (meta, runs) = _dataset(tmp_path_factory, "loadcell", {"load_cell_resonance": {"f_hz": 80.0, "zeta": 0.1}})
    assert truth["best"] == "unexplained" and truth["effect"] == "load_cell_resonance"
    f, GT0 = frf_to_tension(nom)
    _, GT = frf_to_tension(runs)
    _, GV0 = frf_to_tension(nom, "V")
    _, GV = frf_to_tension(runs, "V")
    band = (f > 40) & (f < 130)
    near = np.abs(f - 80.0) < 10.0
    at = np.argmin(np.abs(f - 80.0))
    for ch in (0, 1):
        with np.errstate(invalid="ignore"):  # the DC line is 0/0
            ratio = _smooth(np.abs(GT[:, ch] / GT0[:, ch]))
        k = np.argmax(ratio[band])
        phase = np.degrees(np.angle(np.mean(GT[at - 1:at + 2, ch] / GT0[at - 1:at + 2, ch])))
        v = np.median(np.abs(GV[near, ch] / GV0[near, ch]))
        print(f"u{ch + 1}->T: peak {f[band][k]:.2f} Hz x{ratio[band][k]:.2f}, phase {phase:.1f} deg; u->V ratio {v:.2f}")
        assert abs(f[band][k] - 80.0) < 3.0
        assert ratio[band][k] == pytest.approx(5.0, rel=0.3)
        assert phase == pytest.approx(-90.0, abs=15.0)
        assert 0.8 < v < 1.25


def test_idler_roller_adds_a_second_mode(nominal, tmp_path_factory):
    """idler_roller at 100 Hz (split 0.5): the sensor's span b sees reel 2 directly and reel 1
    through the roller, so G(u1->T)/G(u2->T) turns by < -60 deg near 100 Hz against the nominal
    (within 10 deg of it on 5-25 Hz), and above the mode (150-240 Hz) |u2->T|/|u1->T| is more than
    2.5 times the nominal's (below 1.6 times on 5-25 Hz)."""
    _, _, (_, nom) = nominal
    _, truth, (meta, runs) = _dataset(tmp_path_factory, "idler", {"idler_roller": {"f_hz": 100.0}})
    assert truth["best"] == "unexplained" and truth["effects"] == {"idler_roller": {"f_hz": 100.0, "split": 0.5}}
    f, GT0 = frf_to_tension(nom)
    _, GT = frf_to_tension(runs)
    with np.errstate(invalid="ignore"):  # the DC line is 0/0
        rel = (GT[:, 0] / GT[:, 1]) / (GT0[:, 0] / GT0[:, 1])
    near, low, high = np.abs(f - 100.0) < 5.0, (f > 5) & (f < 25), (f > 150) & (f < 240)
    turn, turn_low = (np.degrees(np.angle(np.mean(rel[b]))) for b in (near, low))
    gain_high, gain_low = (np.median(1 / np.abs(rel[b])) for b in (high, low))
    print(f"relative phase {turn:.1f} deg at 100 Hz, {turn_low:.1f} deg at 5-25 Hz; "
          f"|u2->T|/|u1->T| x{gain_high:.2f} above the mode, x{gain_low:.2f} below")
    assert turn < -60.0 and abs(turn_low) < 10.0
    assert gain_high > 2.5 and gain_low < 1.6
    T = np.concatenate([c["T"] for _, c in runs])
    assert abs(T.mean() - 0.28) < 0.005 and T.min() > 0.15 and T.max() < 0.45


def test_torque_mismatch_scales_the_u2_channel(nominal, tmp_path_factory):
    """torque_mismatch 1.2: |u2->T| is 1.2 times the nominal's (median on 5-100 Hz, +-3 %), |u1->T| unchanged (+-3 %)."""
    _, _, (_, nom) = nominal
    _, truth, (_, runs) = _dataset(tmp_path_factory, "mismatch", {"torque_mismatch": {"ratio": 1.2}})
    f, GT0 = frf_to_tension(nom)
    _, GT = frf_to_tension(runs)
    band = (f > 5) & (f < 100)
    r1, r2 = (np.median(np.abs(GT[band, ch] / GT0[band, ch])) for ch in (0, 1))
    print(f"|u1->T| x{r1:.3f}, |u2->T| x{r2:.3f}")
    assert r1 == pytest.approx(1.0, abs=0.03) and r2 == pytest.approx(1.2, rel=0.03)


def test_operating_point_and_tape_are_the_datasets_own(tmp_path_factory):
    """3.5 m/s, 0.22 N, 15 um tape: dataset.toml's [operating_point] and [plant] say so (K = 3000 N/m,
    E t w / L scaled from Table II), the data's mean speed and tension match it (2 cm/s, 5 mN), the
    references are the set-points, the radius shrinks as eq. (1) says for 15 um at 3.5 m/s (within
    3 %), and the tension resonance is the linear model's at K = 3000 N/m (within 2.5 Hz)."""
    folder, truth, (meta, runs) = _dataset(tmp_path_factory, "op", None, seed=13, speed=3.5, tension=0.22,
                                           thickness=15e-6)
    assert meta["operating_point"] == {"speed": 3.5, "tension": 0.22}
    assert meta["plant"]["thickness"] == 15e-6 and meta["plant"]["K"] == pytest.approx(3000.0, rel=1e-12)
    assert truth["operating_point"] == {"speed": 3.5, "tension": 0.22} and truth["thickness"] == 15e-6
    V = np.concatenate([c["V"] for _, c in runs])
    T = np.concatenate([c["T"] for _, c in runs])
    print(f"mean speed {V.mean():.4f} m/s, mean tension {T.mean():.4f} N")
    assert abs(V.mean() - 3.5) < 0.02 and abs(T.mean() - 0.22) < 0.005
    for _, c in runs:
        assert np.all(c["v_ref"] == 3.5) and np.all(c["T_ref"] == 0.22)
        rate = np.polyfit(c["t"], c["r1"] ** 2, 1)[0]
        assert rate == pytest.approx(-15e-6 * 3.5 / math.pi, rel=0.03)
    f, G = frf_to_tension(runs)
    band = (f > 15) & (f < 90)
    f_model = model_tension_peak(K=3000.0)
    assert f_model > model_tension_peak() + 8.0  # the stiffer tape
    for ch in (0, 1):
        f_peak = f[band][np.argmax(_smooth(np.abs(G[band, ch]), 5))]
        print(f"u{ch + 1}->T peak {f_peak:.2f} Hz, model at K = 3000 N/m {f_model:.2f} Hz")
        assert abs(f_peak - f_model) < 2.5
    with pytest.raises(ValueError, match="speed"):
        make_dataset(folder.parent / "bad", None, seed=1, runs=2, speed=20.0)


def test_random_scenarios_are_reproducible_and_in_range(tmp_path):
    rng1, rng2 = np.random.default_rng(8), np.random.default_rng(8)
    cases = [random_scenario(rng1) for _ in range(200)]
    assert cases == [random_scenario(rng2) for _ in range(200)]
    assert {c["kind"] for c in cases} == {"combination", "outside"}
    seen = set()
    for c in cases:
        names = list(c["effects"])
        seen |= set(names)
        outside = [n for n in names if n in OUTSIDE_RANGES]
        library = [n for n in names if n in LIBRARY_RANGES]
        assert len(outside) + len(library) == len(names) == len(set(names))
        if c["kind"] == "combination":
            assert not outside and 2 <= len(library) <= 3 and c["expected"] == "+".join(names)
        else:
            assert len(outside) == 1 and len(library) <= 1 and c["expected"] == "unexplained"
        for n, params in c["effects"].items():
            ranges = {**LIBRARY_RANGES, **OUTSIDE_RANGES}[n]
            for k, v in params.items():
                if k == "reel":
                    assert v in (1, 2)
                elif n == "torque_mismatch":
                    lo, hi = ranges["ratio"]
                    assert lo <= v <= hi or 2 - hi <= v <= 2 - lo
                else:
                    lo, hi = ranges[k]
                    assert lo <= v <= hi
        assert OPERATING_RANGES["speed"][0] <= c["speed"] <= OPERATING_RANGES["speed"][1]
        assert OPERATING_RANGES["tension"][0] <= c["tension"] <= OPERATING_RANGES["tension"][1]
        assert c["thickness"] in THICKNESSES
    assert seen == set(LIBRARY_RANGES) | set(OUTSIDE_RANGES)
    assert {c["thickness"] for c in cases} == set(THICKNESSES)
    assert all(random_scenario(np.random.default_rng(s), "outside")["kind"] == "outside" for s in range(5))
    scenario = next(c for c in cases if c["kind"] == "outside")
    truth = make_scenario(tmp_path / "s", scenario, seed=2, runs=2)
    meta, runs = load(tmp_path / "s")
    assert truth["best"] == "unexplained" and truth["effects"] == scenario["effects"]
    assert meta["operating_point"] == {"speed": scenario["speed"], "tension": scenario["tension"]}
    assert meta["plant"]["thickness"] == scenario["thickness"]
    assert abs(np.mean([c["V"].mean() for _, c in runs]) - scenario["speed"]) < 0.05


def test_outside_and_library_effects_at_their_extremes_stay_in_range(tmp_path):
    """Both outside effects at their sharpest, with the slowest library lags and delays and the
    softest air film, at 3 m/s, 0.2 N on 15 um tape: the loop holds (T within 0.1-0.35 N, mean
    speed within 2 cm/s)."""
    worst = {"load_cell_resonance": {"f_hz": 60.0, "zeta": 0.05}, "idler_roller": {"f_hz": 60.0, "split": 0.35},
             "measurement_delay": {"tau": 0.008}, "transport_delay": {"tau": 0.010}, "sensor_lag": {"tau": 0.010},
             "amplifier_lag": {"tau": 0.006}, "air_entrainment": {"K_eff": 450.0}}
    make_dataset(tmp_path, worst, seed=3, runs=2, speed=3.0, tension=0.2, thickness=15e-6)
    _, runs = load(tmp_path)
    for _, c in runs:
        assert np.all(c["T"] > 0.1) and np.all(c["T"] < 0.35)
        assert abs(c["V"].mean() - 3.0) < 0.02
    with pytest.raises(ValueError, match="idler_roller"):
        make_dataset(tmp_path / "x", {"idler_roller": {"f_hz": 100.0, "mass": 1.0}}, seed=1, runs=1)


def test_generator_shares_no_code_with_tapeid():
    """Its modules import numpy, scipy and each other (relatively), nothing else of tapeid."""
    import ast

    paths = sorted((Path(__file__).resolve().parents[1] / "tapeid" / "generator2").glob("*.py"))
    assert [p.name for p in paths] == ["__init__.py", "_effects.py", "_experiment.py", "_plant.py", "_simulate.py"]
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [] if node.level else [node.module or ""]  # a relative import stays inside generator2
            else:
                continue
            assert not any(n.split(".")[0] == "tapeid" for n in names), f"{path.name} imports {names}"


def test_startups_steady_speeds_and_1khz_are_keyword_options(tmp_path):
    """``sample_rate_hz=1000``, ``startups=1``, ``steady_speeds=(0.5, 2.0)`` (the logs-only set of
    issue 24): stamps 1 ms apart; the start-up starts at rest (|V| below 0.1 m/s over its first
    10 ms) and ends at the operating speed (within 2 % over its last 0.2 s), its tension held within
    30 mN of 0.28 N; each steady run holds its own speed (mean within 1 %) while [operating_point]
    stays 5 m/s; each record's middle at r1 = 13 mm (0.2 mm); and the noise runs are those of the
    same seed without the extra runs (their random streams are drawn first)."""
    fx = {"sensor_lag": {"tau": 0.004}}
    make_dataset(tmp_path / "d", fx, seed=5, runs=2, sample_rate_hz=1000.0, startups=1, startup_s=1.5,
                 steady_speeds=(0.5, 2.0), steady_s=1.0)
    meta, runs = load(tmp_path / "d")
    assert meta["sample_rate_hz"] == 1000.0 and meta["operating_point"] == {"speed": 5.0, "tension": 0.28}
    assert [e["kind"] for e, _ in runs] == ["noise_injection"] * 2 + ["startup", "steady", "steady"]
    assert [len(c["t"]) for _, c in runs] == [N_SAMPLES] * 2 + [1500, 1000, 1000]
    for _, c in runs:
        assert np.allclose(np.diff(c["t"]), 1e-3, rtol=0, atol=1e-12)
        assert abs(c["r1"][len(c["t"]) // 2] - 13e-3) < 2e-4
    start = runs[2][1]
    print(f"start-up: |V| <= {np.abs(start['V'][:10]).max():.3f} m/s at first, {start['V'][-200:].mean():.3f} m/s "
          f"at the end, T {start['T'].min():.4f}..{start['T'].max():.4f} N")
    assert np.abs(start["V"][:10]).max() < 0.1 and abs(start["V"][-200:].mean() - 5.0) < 0.1
    assert np.abs(start["T"] - 0.28).max() < 0.03
    for (_, c), v in zip(runs[3:], (0.5, 2.0)):
        assert abs(c["V"].mean() - v) < 0.01 * v and np.all(c["v_ref"] == v)
    plain = simulate_dataset(fx, 5, runs=2, sample_rate_hz=1000.0)
    for (_, c), r in zip(runs[:2], plain["runs"]):
        assert np.array_equal(c["T"], r["columns"]["T"]) and np.array_equal(c["u1"], r["columns"]["u1"])
    with pytest.raises(ValueError, match="fs = 1234"):
        simulate_dataset(None, 1, runs=1, sample_rate_hz=1234.0)

"""The second, independent data generator (tests/generator2, issue 6 item 3): layout, physics, determinism.

The generator shares no code with tapeid; neither does this test.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from generator2 import N_SAMPLES, N_STEADY, RANGES, TABLE_II, make_dataset, random_case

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


def frf_to_tension(runs):
    """u -> T (two channels) by the injected noise as instrument: G = (sum Y D^H)(sum U D^H)^-1."""
    f = np.fft.rfftfreq(N_SAMPLES, 1 / FS)
    w = np.hanning(N_SAMPLES)
    YD = np.zeros((len(f), 1, 2), complex)
    UD = np.zeros((len(f), 2, 2), complex)
    for _, c in runs:
        F = lambda x: np.fft.rfft(w * (x - x.mean()))  # noqa: E731
        Dm = np.stack([F(c["d1"]), F(c["d2"])], axis=1)[:, None, :].conj()
        Um = np.stack([F(c["u1"]), F(c["u2"])], axis=1)[:, :, None]
        YD += F(c["T"])[:, None, None] * Dm
        UD += Um * Dm
    G = np.einsum("fij,fjk->fik", YD, _inv(UD))
    return f, G[:, 0, :]


def _inv(A):
    out = np.zeros_like(A)
    out[1:] = np.linalg.inv(A[1:])
    return out


def model_tension_response(f, r1=13e-3, r2=19e-3):
    """u1 -> T and u2 -> T of the paper's linear model, eqs. (14)-(16), at Table II: shape (len(f), 2)."""
    p = TABLE_II
    KJ = p["density"] * p["width"] * math.pi / 2
    J1 = p["J_m"] + KJ * (r1**4 - p["r_inner"] ** 4)
    J2 = p["J_m"] + KJ * (r2**4 - p["r_inner"] ** 4)
    K, D, b, Kt = p["K"], p["D"], p["beta"], p["Kt"]
    A = np.array([[-D * (r2**2 / J2 + r1**2 / J1), -r1 * K + D * b * r1 / J1, r2 * K - D * b * r2 / J2],
                  [r1 / J1, -b / J1, 0], [-r2 / J2, 0, -b / J2]])
    B = np.array([[-r1 * Kt * D / J1, r2 * Kt * D / J2], [Kt / J1, 0], [0, Kt / J2]])
    return np.array([np.linalg.solve(2j * np.pi * fi * np.eye(3) - A, B)[0] for fi in f])


def model_tension_peak():
    f = np.linspace(5, 100, 4000)
    return f[np.argmax(np.abs(model_tension_response(f)[:, 0]))]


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


def test_generator_shares_no_code_with_tapeid():
    import ast

    for path in (Path(__file__).parent / "generator2").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            assert not any(n.split(".")[0] == "tapeid" for n in names), f"{path.name} imports {names}"

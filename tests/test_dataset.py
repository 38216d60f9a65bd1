"""Dataset reading and writing against shared/spec/dataset-format.md (version 1)."""

import math
import os

import numpy as np
import pytest

from tapeid.data import Dataset, load_dataset, write_dataset
from tapeid.errors import DatasetError

FS = 500.0
N = 64


def columns(seed, n=N, extra=True):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    cols = {
        "t": t,
        "u1": -0.1 + 0.01 * rng.standard_normal(n),
        "u2": 0.2 + 0.01 * rng.standard_normal(n),
        "omega1": 384.0 + rng.standard_normal(n),
        "omega2": 263.0 + rng.standard_normal(n),
        "T": 0.28 + 0.01 * rng.standard_normal(n),
        "d1": 0.01 * rng.standard_normal(n),
        "d2": 0.01 * rng.standard_normal(n),
    }
    if extra:
        cols["motor_temp"] = 30.0 + rng.standard_normal(n)   # not in the spec: kept as extra
    return cols


def make(tmp_path, n_runs=3, name="ds", **kw):
    runs = [({"file": f"run-{i:02d}.csv", "kind": "noise_injection", "r1": 0.013, "r2": 0.019},
             columns(i)) for i in range(n_runs)]
    return write_dataset(tmp_path / name, name, FS, runs,
                         plant={"thickness": 10e-6, "D": 2.0},
                         operating_point={"speed": 5.0, "tension": 0.28},
                         truth={"K": 2000.0}, notes="made by a test", **kw)


def rewrite_csv(path, edit):
    """Apply edit(lines) to the text lines of a CSV and write it back."""
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")


def set_cell(path, row, column, value):
    """Set data row `row` (1-based) of `column` to the string `value`."""
    def edit(lines):
        header = lines[0].split(",")
        cells = lines[row].split(",")
        cells[header.index(column)] = value
        lines[row] = ",".join(cells)
        return lines
    rewrite_csv(path, edit)


def rewrite_toml(folder, old, new):
    p = folder / "dataset.toml"
    text = p.read_text()
    assert old in text, (old, text)
    p.write_text(text.replace(old, new))


# ----------------------------------------------------------------------------- round trip


def test_write_then_load_round_trips_every_value(tmp_path):
    folder = make(tmp_path)
    ds = load_dataset(folder)
    assert isinstance(ds, Dataset)
    assert (ds.name, ds.sample_rate_hz, ds.notes) == ("ds", 500.0, "made by a test")
    assert ds.operating_point == {"speed": 5.0, "tension": 0.28}
    assert ds.truth == {"K": 2000.0}
    assert ds.plant.thickness == 10e-6 and ds.plant.D == 2.0
    assert ds.plant.r_inner == 9.75e-3          # absent key: Table II
    assert len(ds.runs) == 3
    for i, run in enumerate(ds.runs):
        want = columns(i)
        assert run.kind == "noise_injection" and run.r1 == 0.013 and run.r2 == 0.019
        np.testing.assert_array_equal(run.t, want["t"])          # 17 digits: exact
        for name in ("u1", "u2", "omega1", "omega2", "T", "d1", "d2", "motor_temp"):
            np.testing.assert_allclose(run.signals[name], want[name], rtol=1e-11, atol=0)
        assert "motor_temp" in run.signals                         # extra column kept
        assert run.u.shape == (N, 2) and run.d.shape == (N, 2)
    # the result is immutable
    with pytest.raises(ValueError):
        ds.runs[0].t[0] = 1.0
    with pytest.raises(TypeError):
        ds.runs[0].signals["u1"] = np.zeros(N)


def test_tape_speed_is_eq10_with_radii_integrated_from_eq1_eq2(tmp_path):
    ds = load_dataset(make(tmp_path))
    run = ds.runs[0]
    r1, r2 = run.radii(ds.plant.thickness)
    w1, w2 = run.signals["omega1"], run.signals["omega2"]
    # eq. (1): dr1/dt = -eps w1/(2 pi); over 63 steps of ~384 rad/s the reel loses ~0.077 mm
    expected_r1_end = 0.013 - 10e-6 / (2 * math.pi) * np.trapezoid(w1, run.t)
    assert r1[-1] == pytest.approx(expected_r1_end, rel=1e-12)
    assert 0.013 - r1[-1] == pytest.approx(10e-6 / (2 * np.pi) * 384.0 * (N - 1) / FS, rel=0.01)
    assert r2[-1] > 0.019
    np.testing.assert_allclose(run.tape_speed(ds.plant.thickness), 0.5 * (r1 * w1 + r2 * w2))


def test_a_spreadsheet_clock_with_six_digits_is_accepted(tmp_path):
    """A clock written as %.6g (0.5 % step error at t ~ 2 s) is still the uniform 500 Hz clock."""
    runs = []
    for i in range(2):
        cols = columns(i, n=1024)
        cols["t"] = cols["t"] + 1.0    # t from 1 s to 3 s: 5 decimals left of 6 digits
        runs.append(({"file": f"r{i}.csv", "kind": "noise_injection", "r1": 0.013,
                      "r2": 0.019}, cols))
    folder = write_dataset(tmp_path / "sheet", "sheet", FS, runs)
    for i in range(2):
        p = folder / f"r{i}.csv"
        lines = p.read_text().splitlines()
        out = [lines[0]]
        for line in lines[1:]:
            cells = line.split(",")
            cells[0] = f"{float(cells[0]):.6g}"
            out.append(",".join(cells))
        p.write_text("\r\n".join(out) + "\r\n")           # and Windows line ends
    ds = load_dataset(folder / "dataset.toml")
    assert ds.runs[1].t[0] == 1.0 and ds.runs[1].t[-1] == pytest.approx(1 + 1023 / FS, abs=1e-5)


def test_write_refuses_to_replace_without_overwrite_and_is_atomic(tmp_path):
    folder = make(tmp_path)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        make(tmp_path)
    # a failing write (a run the reader would refuse) leaves the old dataset intact
    bad = columns(0)
    bad["T"][5] = np.nan
    with pytest.raises(DatasetError, match="row 6"):
        write_dataset(folder, "ds", FS, [({"file": "run-00.csv", "kind": "noise_injection",
                                           "r1": 0.013, "r2": 0.019}, bad)], overwrite=True)
    assert len(load_dataset(folder).runs) == 3
    assert sorted(os.listdir(tmp_path)) == ["ds"]          # no temporary folder left behind
    write_dataset(folder, "ds2", FS, [({"file": "a.csv", "kind": "steady", "r1": 0.015,
                                        "r2": 0.017}, columns(7))], overwrite=True)
    ds = load_dataset(folder)
    assert ds.name == "ds2" and [r.file.name for r in ds.runs] == ["a.csv"]


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("value, word", [("nan", "nan"), ("inf", "inf"), ("-inf", "inf")])
def test_non_finite_sample_names_file_row_and_column(tmp_path, value, word):
    folder = make(tmp_path)
    set_cell(folder / "run-01.csv", 17, "omega2", value)
    with pytest.raises(DatasetError) as exc:
        load_dataset(folder)
    msg = str(exc.value)
    assert "run-01.csv" in msg and "data row 17" in msg and "'omega2'" in msg and word in msg


def test_text_in_a_cell_names_file_row_and_column(tmp_path):
    folder = make(tmp_path)
    set_cell(folder / "run-02.csv", 9, "u1", "0,5")   # a decimal comma adds a cell
    with pytest.raises(DatasetError, match=r"run-02.csv: data row 9 .* cells, expected 9"):
        load_dataset(folder)
    folder = make(tmp_path, name="b")
    set_cell(folder / "run-00.csv", 3, "T", "abc")
    with pytest.raises(DatasetError, match=r"run-00.csv: data row 3 .*column 'T': 'abc'"):
        load_dataset(folder)


def test_non_uniform_clock_names_the_row(tmp_path):
    folder = make(tmp_path)
    # row 40 is late by 25 % of a step
    set_cell(folder / "run-00.csv", 40, "t", repr(39 / FS + 0.25 / FS))
    with pytest.raises(DatasetError, match=r"run-00.csv: data row 40 .*column 't'.*uniform"):
        load_dataset(folder)


def test_dropped_sample_is_a_non_uniform_clock(tmp_path):
    folder = make(tmp_path)
    rewrite_csv(folder / "run-01.csv", lambda lines: lines[:21] + lines[22:])  # drop data row 21
    with pytest.raises(DatasetError, match=r"run-01.csv: data row 21 .*column 't'"):
        load_dataset(folder)


def test_time_going_backwards_names_the_row(tmp_path):
    folder = make(tmp_path)
    set_cell(folder / "run-00.csv", 30, "t", repr(28 / FS))
    with pytest.raises(DatasetError, match=r"data row 30 .*does not increase"):
        load_dataset(folder)


def test_sample_rate_disagreeing_with_the_clock(tmp_path):
    folder = make(tmp_path)
    rewrite_toml(folder, "sample_rate_hz = 500.0", "sample_rate_hz = 1000.0")
    with pytest.raises(DatasetError) as exc:
        load_dataset(folder)
    msg = str(exc.value)
    assert "run-00.csv" in msg and "column 't'" in msg and "500 Hz" in msg and "1000.0" in msg


@pytest.mark.parametrize("wrong, suggestion", [("omega_2", "omega_2"), ("Omega2", "Omega2"),
                                               ("omega2 ", None)])
def test_misnamed_column_is_refused_with_the_near_name(tmp_path, wrong, suggestion):
    folder = make(tmp_path)
    rewrite_csv(folder / "run-02.csv",
                lambda lines: [lines[0].replace("omega2", wrong)] + lines[1:])
    if suggestion is None:          # surrounding spaces are not a different name
        assert load_dataset(folder).runs[2].signals["omega2"].size == N
        return
    with pytest.raises(DatasetError) as exc:
        load_dataset(folder)
    msg = str(exc.value)
    assert "run-02.csv" in msg and "required column 'omega2' is missing" in msg
    assert f"did you mean {suggestion!r}" in msg


def test_missing_column(tmp_path):
    folder = make(tmp_path)

    def drop_t(lines):
        return [",".join(c for j, c in enumerate(line.split(",")) if j != 5) for line in lines]

    rewrite_csv(folder / "run-01.csv", drop_t)     # column 5 is T
    with pytest.raises(DatasetError, match=r"run-01.csv: required column 'T' is missing"):
        load_dataset(folder)


def test_a_run_shorter_than_its_neighbours(tmp_path):
    folder = make(tmp_path)
    rewrite_csv(folder / "run-01.csv", lambda lines: lines[:-10])
    with pytest.raises(DatasetError) as exc:
        load_dataset(folder)
    msg = str(exc.value)
    assert "run-01.csv" in msg and "54 samples" in msg and "2 noise_injection run(s) have 64" in msg


@pytest.mark.parametrize("key, value", [("r1", "0.025"), ("r2", "0.005")])
def test_run_radius_outside_the_plant_radii(tmp_path, key, value):
    folder = make(tmp_path)
    text = (folder / "dataset.toml").read_text()
    # change the key in the second [[run]] table only
    head, sep, tail = text.partition('file = "run-01.csv"')
    tail = tail.replace(f"{key} = 0.0{'13' if key == 'r1' else '19'}", f"{key} = {value}", 1)
    (folder / "dataset.toml").write_text(head + sep + tail)
    with pytest.raises(DatasetError) as exc:
        load_dataset(folder)
    msg = str(exc.value)
    assert "[[run]] number 2" in msg and "run-01.csv" in msg and f"{key} = {value}" in msg
    assert "[0.00975, 0.0212] m" in msg


@pytest.mark.parametrize("old, new, match", [
    ('format = "tapeid-dataset/1"\n', "", r"dataset.toml: missing the required key 'format'"),
    ('format = "tapeid-dataset/1"', 'format = "tapeid-dataset/2"',
     r"format = 'tapeid-dataset/2', expected exactly 'tapeid-dataset/1'"),
    ('kind = "noise_injection"', 'kind = "noise"', r"\[\[run\]\] number 1 .*unknown kind 'noise'"),
    ("sample_rate_hz = 500.0\n", "", "missing 'sample_rate_hz'"),
    ('file = "run-02.csv"', 'file = "run-09.csv"', r"run-09.csv: run file listed in dataset.toml does not exist"),
    ("thickness = 1e-05", "thickness = -1e-05", r"dataset.toml: \[plant\].*'thickness'"),
], ids=["no format", "other format", "unknown kind", "no sample rate", "no run file", "negative thickness"])
def test_a_missing_or_wrong_key_of_dataset_toml(tmp_path, old, new, match):
    folder = make(tmp_path)
    rewrite_toml(folder, old, new)
    with pytest.raises(DatasetError, match=match):
        load_dataset(folder)


def test_a_folder_without_dataset_toml(tmp_path):
    with pytest.raises(DatasetError, match="no dataset.toml"):
        load_dataset(tmp_path)

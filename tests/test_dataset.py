"""Dataset reading and writing against shared/spec/dataset-format.md (version 1)."""

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tapeid.data import Dataset, load_dataset, write_dataset
from tapeid.errors import DatasetError
from tapeid.ident import assess_dataset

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
    bad["t"][5] = np.nan  # a clock the reader cannot read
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
def test_non_finite_sample_excludes_its_run_and_a_non_finite_clock_names_file_row_and_column(tmp_path, value, word):
    """A NaN or inf signal sample is its run's problem (issue 22): the dataset loads, the assessment
    excludes that run naming the signal and where; a non-finite time stamp cannot be read at all."""
    folder = make(tmp_path)
    set_cell(folder / "run-01.csv", 17, "omega2", value)
    ds = load_dataset(folder)
    assert len(ds.runs) == 3 and not np.isfinite(ds.runs[1].signals["omega2"][16])
    # (these 64-sample runs are all too short for an analysis: the reasons tell the NaN run apart)
    reasons = {r.file: r.reason for r in assess_dataset(ds).excluded}
    assert "non-finite samples in omega2" in reasons["run-01.csv"]
    assert f"t = {ds.runs[1].t[16]:.6g} s" in reasons["run-01.csv"], reasons
    assert "too short" in reasons["run-00.csv"] and "non-finite" not in reasons["run-00.csv"] + reasons["run-02.csv"]
    set_cell(folder / "run-02.csv", 9, "t", value)
    with pytest.raises(DatasetError) as exc:
        load_dataset(folder)
    msg = str(exc.value)
    assert "run-02.csv" in msg and "data row 9" in msg and "'t'" in msg and word in msg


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
    # row 40 is late by 25 % of a step: beyond jitter (20 %), and the strict reader's 1 %
    set_cell(folder / "run-00.csv", 40, "t", repr(39 / FS + 0.25 / FS))
    for strict in (False, True):
        with pytest.raises(DatasetError, match=r"run-00.csv: data row 40 .*column 't'.*uniform"):
            load_dataset(folder, strict_clock=strict)


def test_strict_clock_refuses_a_dropped_sample(tmp_path):
    folder = make(tmp_path)
    rewrite_csv(folder / "run-01.csv", lambda lines: lines[:21] + lines[22:])  # drop data row 21
    with pytest.raises(DatasetError, match=r"run-01.csv: data row 21 .*column 't'"):
        load_dataset(folder, strict_clock=True)


def test_strict_clock_refuses_time_going_backwards_naming_the_row(tmp_path):
    folder = make(tmp_path)
    set_cell(folder / "run-00.csv", 30, "t", repr(28 / FS))
    with pytest.raises(DatasetError, match=r"data row 30 .*does not increase"):
        load_dataset(folder, strict_clock=True)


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


# ----------------------------------------------------------------------------- clocks as they are
# shared/spec/dataset-format.md, "Clocks": jitter accepted on the nominal grid, a gap splits the run,
# a repeated or out-of-order stamp is dropped, a drifting clock refused; strict_clock refuses all.

def write_t(path, t):
    """Replace the t column (the first) of a run file by ``t``, printed with 17 digits."""
    lines = path.read_text().splitlines()
    path.write_text("\n".join([lines[0]] + [f"{x:.17g}," + line.split(",", 1)[1]
                                            for x, line in zip(t, lines[1:])]) + "\n")


def make_long(tmp_path, kinds=("noise_injection", "noise_injection", "steady"), n=1024, name="long"):
    runs = [({"file": f"run-{i:02d}.csv", "kind": kind, "r1": 0.013, "r2": 0.019}, columns(i, n=n))
            for i, kind in enumerate(kinds)]
    return write_dataset(tmp_path / name, name, FS, runs, plant={"thickness": 10e-6})


def test_jittered_stamps_are_read_on_the_nominal_grid_and_the_jitter_reported(tmp_path):
    folder = make_long(tmp_path)
    rng = np.random.default_rng(3)
    e = rng.uniform(-0.1, 0.1, 1024)              # up to 10 % of a sample, no cumulative error
    write_t(folder / "run-01.csv", (np.arange(1024) + e) / FS)
    ds = load_dataset(folder)
    run = ds.runs[1]
    assert run.n_samples == 1024 and run.segment is None
    # on the grid a + n / fs, a the least-squares intercept: within a few us of the true grid
    np.testing.assert_allclose(np.diff(run.t), 1 / FS, rtol=1e-9)
    assert abs(run.t[0]) < 0.01 / FS
    (f,) = ds.findings
    assert (f.run, f.file, f.kind, f.time_s, f.count) == (1, "run-01.csv", "clock_jitter", None, 0)
    # uniform on +-0.1: rms 0.1/sqrt(3) = 0.0577, max just under 0.1 (of a sample)
    assert f.values["rms"] == pytest.approx(0.1 / math.sqrt(3), rel=0.05)
    assert 0.095 < f.values["max"] < 0.11      # from the fitted line, not the true grid
    assert f.values["rate_hz"] == pytest.approx(FS, rel=1e-4)
    assert "run-01.csv" in f.message and "grid" in f.message
    assert f.to_json()["values"]["max"] == f.values["max"]
    with pytest.raises(TypeError):
        f.values["rms"] = 0.0                     # an immutable record
    # the signals are the file's, sample for sample
    np.testing.assert_allclose(run.signals["T"], columns(1, n=1024)["T"], rtol=1e-11)
    with pytest.raises(DatasetError, match=r"run-01.csv: data row \d+ .*column 't'.*uniform"):
        load_dataset(folder, strict_clock=True)


def test_a_gap_splits_a_run_and_is_reported_with_the_time_and_the_samples_missing(tmp_path):
    folder = make_long(tmp_path, kinds=("steady",), n=2000)
    rewrite_csv(folder / "run-00.csv", lambda lines: lines[:801] + lines[804:])  # rows 801..803 lost
    ds = load_dataset(folder)
    a, b = ds.runs
    assert (a.source_run, a.segment, b.source_run, b.segment) == (0, 0, 0, 1)
    assert (a.n_samples, b.n_samples) == (800, 1197)
    assert b.t[0] == pytest.approx(803 / FS, abs=1e-9)     # the grid goes on across the gap
    assert b.label == "run-00.csv (segment 2 of 2)"
    want = columns(0, n=2000)
    np.testing.assert_allclose(b.signals["omega1"], want["omega1"][803:], rtol=1e-11)
    # segment 2 starts at the radius the reels reached, integrated across the gap (eq. (1))
    w1 = want["omega1"]
    r1_803 = 0.013 - 10e-6 / (2 * np.pi) * (np.trapezoid(w1[:800], dx=1 / FS) + 0.5 * (w1[799] + w1[803]) * 4 / FS)
    assert b.r1 == pytest.approx(r1_803, rel=1e-12)
    (gap,) = ds.findings
    assert (gap.run, gap.kind, gap.count) == (0, "gap", 3)
    assert gap.time_s == pytest.approx(799 / FS) and gap.values["step_s"] == pytest.approx(4 / FS)
    assert "3 sample(s) missing after t = 1.598 s" in gap.message
    # a segment is a run of its own when written out
    assert [r.table["file"] for r in ds.runs] == ["run-00-1.csv", "run-00-2.csv"]
    with pytest.raises(DatasetError, match=r"data row 801 .*column 't'"):
        load_dataset(folder, strict_clock=True)


def test_noise_injection_segments_of_half_the_runs_length_are_kept_shorter_ones_left_out_and_said_so(tmp_path):
    folder = make_long(tmp_path)
    rewrite_csv(folder / "run-00.csv", lambda lines: lines[:301] + lines[303:])
    ds = load_dataset(folder)
    # 300 + 722 samples either side of the gap: the 722 are used on their own DFT lines (at least
    # half of the other runs' 1024, `min_noise_segment`), the 300 are too few
    assert [(r.source_run, r.segment, r.n_samples) for r in ds.runs] == [(0, 1, 722), (1, None, 1024),
                                                                         (2, None, 1024)]
    kinds = [(f.kind, f.count) for f in ds.findings]
    assert kinds == [("segment_unused", 300), ("gap", 2)]   # in time order
    assert "shorter than the 512 samples (half of the other noise_injection runs' 1024)" in ds.findings[0].message
    np.testing.assert_allclose(ds.runs[0].signals["u1"], columns(0, n=1024)["u1"][302:], rtol=1e-11)


def test_a_short_segment_of_another_kind_is_left_out(tmp_path):
    folder = make_long(tmp_path, kinds=("startup",), n=1024)
    rewrite_csv(folder / "run-00.csv", lambda lines: lines[:101] + lines[102:])
    ds = load_dataset(folder)
    assert [(r.segment, r.n_samples) for r in ds.runs] == [(1, 923)]
    assert [(f.kind, f.count) for f in ds.findings] == [("segment_unused", 100), ("gap", 1)]


@pytest.mark.parametrize("edit, row", [
    (lambda lines: lines[:301] + [lines[300]] + lines[301:], 301),             # row 300 written twice
    (lambda lines: lines[:300] + [lines[301], lines[300]] + lines[302:], 300),  # rows 300 and 301 swapped
])
def test_a_repeated_or_out_of_order_stamp_is_dropped(tmp_path, edit, row):
    folder = make_long(tmp_path, kinds=("steady",))
    rewrite_csv(folder / "run-00.csv", edit)
    ds = load_dataset(folder)
    dropped = ds.findings_of_kind("dropped_stamp")
    assert [(f.run, f.count) for f in dropped] == [(0, 1)]
    assert f"data row {row} " in dropped[0].message
    # a repeated sample leaves the run whole; a swapped one leaves a gap of one sample
    assert [r.n_samples for r in ds.runs] == ([1024] if row == 301 else [300, 723])
    with pytest.raises(DatasetError, match="does not increase|uniform"):
        load_dataset(folder, strict_clock=True)


def test_a_clock_that_drifts_from_the_sample_rate_is_refused_with_its_rate(tmp_path):
    folder = make_long(tmp_path, kinds=("steady",))
    write_t(folder / "run-00.csv", np.arange(1024) * 1.002 / FS)        # 0.2 % slow
    with pytest.raises(DatasetError, match=r"runs at 499\.0\d* Hz .*sample_rate_hz = 500.0.*0.1 %"):
        load_dataset(folder)
    write_t(folder / "run-00.csv", np.arange(1024) * 1.0005 / FS)       # 0.05 %: within the 0.1 %
    ds = load_dataset(folder)
    assert ds.runs[0].n_samples == 1024
    np.testing.assert_allclose(np.diff(ds.runs[0].t), 1 / FS, rtol=1e-9)  # on the nominal grid
    (f,) = ds.findings
    assert (f.kind, f.time_s, f.count) == ("clock_rate", None, 0)
    assert f.values["rate_hz"] == pytest.approx(FS / 1.0005, rel=1e-9) and "-0.05 % off" in f.message
    with pytest.raises(DatasetError, match=r"runs at 499.75\d* Hz .*0.0001 relative"):
        load_dataset(folder, strict_clock=True)


# ----------------------------------------------------------------------------- the user's own layout
# shared/spec/dataset-format.md, "Your own column names, units and files"

RENAME = {"T": "tension_mN", "omega1": "w1", "u1": "cmd_1"}
COLUMNS_TABLE = '[columns]\nT = { name = "tension_mN", scale = 0.001 }\nomega1 = "w1"\nu1 = "cmd_1"\n'


def own_names(path, rename=RENAME):
    """Rename the header cells of a run file and write its T in mN."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    j = header.index("T")
    out = [",".join(rename.get(h, h) for h in header)]
    for line in lines[1:]:
        cells = line.split(",")
        cells[j] = repr(float(cells[j]) * 1000.0)
        out.append(",".join(cells))
    path.write_text("\n".join(out) + "\n")


def with_columns(folder, table=COLUMNS_TABLE):
    p = folder / "dataset.toml"
    text = p.read_text()
    head, sep, tail = text.partition("[[run]]")
    p.write_text(head + table + "\n" + sep + tail)


def test_a_columns_table_maps_and_scales_the_files_columns(tmp_path):
    folder = make(tmp_path)
    for i in range(3):
        own_names(folder / f"run-{i:02d}.csv")
    with_columns(folder)
    ds = load_dataset(folder)
    for i, run in enumerate(ds.runs):
        want = columns(i)
        for name in ("u1", "u2", "omega1", "omega2", "T", "d1", "d2", "motor_temp"):
            np.testing.assert_allclose(run.signals[name], want[name], rtol=1e-11, atol=0)
        assert not {"tension_mN", "w1", "cmd_1"} & set(run.signals)      # known under tapeid's names only
    assert ds.findings == ()


def test_one_csv_holding_every_run_with_a_run_column(tmp_path):
    folder = make(tmp_path)
    rows = []
    for i in range(3):
        lines = (folder / f"run-{i:02d}.csv").read_text().splitlines()
        header = lines[0]
        rows += [f"{i},{line}" for line in lines[1:]]
        (folder / f"run-{i:02d}.csv").unlink()
    (folder / "log.csv").write_text("\n".join(["run," + header] + rows) + "\n")
    text = (folder / "dataset.toml").read_text()
    for i in range(3):      # the [[run]] tables need no file (tomli_w writes them inline)
        text = text.replace(f'file = "run-{i:02d}.csv", ', "")
    (folder / "dataset.toml").write_text(text.replace('format = "tapeid-dataset/1"\n', 'format = "tapeid-dataset/1"\n'
                                                      'file = "log.csv"\nrun_column = "run"\n'))
    ds = load_dataset(folder)
    assert [(r.source_run, r.label, r.n_samples) for r in ds.runs] == [
        (i, f"log.csv (run {i})", N) for i in range(3)]
    for i, run in enumerate(ds.runs):
        np.testing.assert_allclose(run.signals["omega2"], columns(i)["omega2"], rtol=1e-11)
        assert "run" not in run.signals
    # written out, it is a dataset of one file a run
    from tapeid.artefacts import write_dataset_folder
    again = load_dataset(write_dataset_folder(ds, tmp_path / "again"))
    assert [r.file.name for r in again.runs] == ["log-run00.csv", "log-run01.csv", "log-run02.csv"]
    np.testing.assert_allclose(again.runs[2].signals["T"], columns(2)["T"], rtol=1e-11)
    # a run number that is not one, and a run without rows
    set_cell(folder / "log.csv", 5, "run", "1.5")
    with pytest.raises(DatasetError, match=r"log.csv: data row 5 \(line 6\), column 'run': 1.5 is not a run number; "
                                           r"expected an integer 0..2"):
        load_dataset(folder)
    set_cell(folder / "log.csv", 5, "run", "0")
    rewrite_csv(folder / "log.csv", lambda lines: [line for line in lines if not line.startswith("2,")])
    with pytest.raises(DatasetError, match=r"log.csv: no row has run = 2, but dataset.toml has a \[\[run\]\] number 3"):
        load_dataset(folder)


@pytest.mark.parametrize("table, match", [
    ('[columns]\nT = { name = "tension_N", scale = 0.001 }\nomega1 = "w1"\nu1 = "cmd_1"\n',
     r"run-00.csv: column 'tension_N' that \[columns\] maps to T is missing from the header .*did you mean 'tension_mN'"),
    ('[columns]\nT = { name = "tension_mN", scale = 0 }\nomega1 = "w1"\nu1 = "cmd_1"\n',
     r"dataset.toml: \[columns\] T: scale = 0; expected a finite non-zero number"),
    ('[columns]\nT = { name = "tension_mN", scale = "mN" }\nomega1 = "w1"\nu1 = "cmd_1"\n',
     r"dataset.toml: \[columns\] T: scale = 'mN'; expected a finite non-zero number"),
    ('[columns]\nT = { name = "tension_mN", unit = "mN" }\n',
     r"dataset.toml: \[columns\] T has unknown key\(s\) 'unit'"),
    ('[columns]\nT = { name = "tension_mN", scale = 0.001 }\nomgea1 = "w1"\nu1 = "cmd_1"\n',
     r"dataset.toml: \[columns\] maps 'omgea1', which is not a column of the format \(did you mean 'omega1'\?\)"),
    ('[columns]\nT = { name = "tension_mN", scale = 0.001 }\nomega1 = "w1"\nu2 = "cmd_1"\n',
     r"run-00.csv: column 'u2' is in the file but \[columns\] maps u2 to the file's column 'cmd_1'"),
    ('[columns]\nT = { name = "tension_mN", scale = 0.001 }\nomega1 = "w1"\nomega2 = "w1"\n',
     r"dataset.toml: \[columns\] maps omega1 and omega2 to the same file column 'w1'"),
    ('[columns]\nT = { name = "tension_mN", scale = 0.001 }\nomega1 = "w1"\n',
     r"run-00.csv: required column 'u1' is missing from the header t, cmd_1, u2, w1, .*; required .*\[columns\]"),
    ('[columns]\nT = 3\n', r"dataset.toml: \[columns\] T = 3; expected the file's column name"),
    ('columns = "T=tension"\n', r"dataset.toml: \[columns\] must be a table"),
    ('run_column = "run"\n', r"dataset.toml: run_column = 'run' but no top-level 'file'"),
    ('file = "log.csv"\n', r"dataset.toml: file = 'log.csv' holds the 3 runs but there is no run_column"),
], ids=["missing mapped column", "zero scale", "text scale", "unknown key", "unknown tapeid name", "shadowed column",
        "one column twice", "required unmapped", "not a name", "not a table", "run column without file",
        "file without run column"])
def test_a_bad_columns_table_names_the_file_the_field_and_what_was_expected(tmp_path, table, match):
    folder = make(tmp_path)
    for i in range(3):
        own_names(folder / f"run-{i:02d}.csv")
    if table.startswith(("run_column", "file", "columns =")):   # top-level keys go before any table
        p = folder / "dataset.toml"
        p.write_text(table + p.read_text())
    else:
        with_columns(folder, table)
    with pytest.raises(DatasetError, match=match):
        load_dataset(folder)


# ----------------------------------------------------------------------------- what the fit makes of them
# datasets/paper-fig4 (20 noise-injection runs of 1024 samples) with its CSV time columns perturbed. The
# standard errors are those identify reports (the larger of the Fisher and the between-runs jackknife).

PAPER_FIG4 = Path(__file__).resolve().parents[1] / "datasets" / "paper-fig4"
GAPPED_RUNS = (3, 9, 15)


def perturbed_copy(dest, edit):
    shutil.copytree(PAPER_FIG4, dest)
    for p in sorted(dest.glob("run-*.csv")):
        lines = p.read_text().splitlines()
        p.write_text("\n".join(edit(int(p.stem[-2:]), lines)) + "\n")
    return dest


@pytest.fixture(scope="module")
def fig4_fits(tmp_path_factory):
    from tapeid.ident import identify

    tmp = tmp_path_factory.mktemp("fig4")

    def gaps(i, lines):        # two samples lost in runs 3, 9 and 15, each at its own place
        k = 200 + 30 * i
        return lines[:k] + lines[k + 2:] if i in GAPPED_RUNS else lines

    rng = np.random.default_rng(7)

    def jitter(i, lines):      # every stamp off by up to 10 % of a sample, independently
        return [lines[0]] + [f"{float(line.split(',', 1)[0]) + rng.uniform(-0.1, 0.1) / 500:.9f},"
                             + line.split(",", 1)[1] for line in lines[1:]]

    folders = {"clean": PAPER_FIG4, "gaps": perturbed_copy(tmp / "gaps", gaps),
               "jitter": perturbed_copy(tmp / "jitter", jitter)}
    return {name: (load_dataset(folder), identify(load_dataset(folder))) for name, folder in folders.items()}


def test_gaps_in_3_of_20_runs_leave_the_parameters_within_1_standard_error(fig4_fits):
    ds, fit = fig4_fits["gaps"]
    assert [(f.run, f.count) for f in ds.findings_of_kind("gap")] == [(i, 2) for i in GAPPED_RUNS]
    # the 17 whole runs and the longer segment of each gapped run (at least half of the 1024 samples,
    # `min_noise_segment`), each on its own DFT lines: 38.7 s of the 41.0 logged, where only the 17 whole
    # runs (34.8 s) were used before the estimator took runs of unequal lengths
    assert [(r.source_run, r.n_samples) for r in ds.runs if r.segment is not None] == [(3, 733), (9, 553), (15, 649)]
    assert len(ds.runs) == 20 and sum(r.n_samples for r in ds.runs) == 17 * 1024 + 733 + 553 + 649
    assert [(f.run, f.count) for f in ds.findings_of_kind("segment_unused")] == [(3, 289), (9, 469), (15, 373)]
    assert fit.frf.n_runs == 20
    # the response of the segmented dataset is the gap-free one's within its own standard errors (2-100 Hz)
    from tapeid.ident import estimate_frf  # here, as the fixture imports identify: test_dataset collects without tapeid.ident

    seg, whole = estimate_frf(ds), estimate_frf(fig4_fits["clean"][0])
    np.testing.assert_array_equal(seg.freqs_hz, whole.freqs_hz)
    band = (seg.freqs_hz >= 2) & (seg.freqs_hz <= 100)
    for ch in seg.channels:
        z = np.abs(seg.channel(ch) - whole.channel(ch))[band] / seg.std(ch)[band]
        assert np.median(z) < 0.4 and np.quantile(z, 0.95) < 1.0 and z.max() < 1.5, (ch, np.median(z), z.max())
    _, clean = fig4_fits["clean"]
    assert fit.structure == clean.structure
    for name, value in clean.fit.params.items():
        se = clean.fit.standard_errors[name]
        assert abs(fit.fit.params[name] - value) < se, (name, fit.fit.params[name], value, se)


def test_stamps_jittered_by_10_percent_leave_the_parameters_within_0_2_standard_errors(fig4_fits):
    ds, fit = fig4_fits["jitter"]
    jit = ds.findings_of_kind("clock_jitter")
    assert [f.run for f in jit] == list(range(20)) and len(ds.runs) == 20
    assert all(0.09 < f.values["max"] < 0.11 and 0.05 < f.values["rms"] < 0.065 for f in jit)
    _, clean = fig4_fits["clean"]
    assert fit.structure == clean.structure
    for name, value in clean.fit.params.items():
        assert abs(fit.fit.params[name] - value) < 0.2 * clean.fit.standard_errors[name], name


@pytest.mark.parametrize("command", ["identify", "diagnose"])
def test_strict_clock_on_the_command_line_refuses_what_the_reader_accepts(tmp_path, capsys, command):
    from tapeid.cli import main

    folder = make_long(tmp_path, kinds=("noise_injection", "noise_injection"))
    rewrite_csv(folder / "run-01.csv", lambda lines: lines[:501] + lines[502:])
    assert main([command, str(folder), "--strict-clock"]) == 2
    err = capsys.readouterr().err
    assert f"tapeid {command}: error:" in err and "run-01.csv: data row 501" in err and "uniform" in err


def test_a_multisine_run_split_at_a_gap_keeps_whole_periods_on_its_grid(tmp_path):
    runs = [({"file": f"run-{i:02d}.csv", "kind": "noise_injection", "r1": 0.013, "r2": 0.019,
              "multisine_block": i}, columns(i, n=1024)) for i in range(2)]
    folder = write_dataset(tmp_path / "ms", "ms", FS, runs, plant={"thickness": 10e-6},
                           multisine={"period_samples": 64, "periods": 16, "blocks": 2, "lines": [1, 2, 3]})
    for i in range(2):      # sample 300 lost in both runs: grid 0..299 and 301..1023
        rewrite_csv(folder / f"run-{i:02d}.csv", lambda lines: lines[:301] + lines[302:])
    ds = load_dataset(folder)
    # segment 1 keeps periods 0..3 (256 samples), segment 2 periods 5..15 (grid 320..1023, 704 samples);
    # the runs are combined at one length: the 704-sample segments, the shorter ones left out
    assert [(r.source_run, r.segment, r.n_samples, r.multisine_block) for r in ds.runs] == [(0, 1, 704, 0),
                                                                                             (1, 1, 704, 1)]
    assert ds.runs[0].t[0] == pytest.approx(320 / FS, abs=1e-9)
    np.testing.assert_allclose(ds.runs[1].signals["u2"], columns(1, n=1024)["u2"][320:], rtol=1e-11)
    unused = [(f.run, f.count) for f in ds.findings_of_kind("segment_unused")]
    assert sorted(unused) == [(0, 19), (0, 44), (0, 256), (1, 19), (1, 44), (1, 256)]

"""The figures README.md quotes, against today's output (issue 25, item 4).

    python tools/readme_figures.py            # runs the README's lines in a temporary folder, prints the table
    python tools/readme_figures.py --from DIR # reads what those lines wrote in DIR (fit.json, tune.txt, diagnose.json)
    python tools/readme_figures.py --notebook notebooks/02-lab.ipynb ...   # executes the notebooks, prints theirs
    python tools/readme_figures.py --records  # the benchmarks' figures against their last recorded run
    python tools/readme_figures.py --list     # every figure checked, and where

Each `Figure` is a regular expression that must match README.md exactly once; its groups are the
numbers the README prints. A printed figure holds when today's value is within 0.6 units of its
last printed digit (it rounds to it, with room for the last digit of a solver's tolerance). Three
kinds, by where today's value comes from:

- `FIGURES`: the output of the README's own command lines (``tapeid identify datasets/paper-fig4
  --json > fit.json``, ``tapeid tune ...``, ``tapeid diagnose ...``) and of the model (``describe``);
  tests/test_readme.py checks them on the outputs of its newcomer run (no computation of its own).
- `EMITTED`: the notebooks' and the tests' figures. Each notebook displays the figures it computes
  as data (MIME type `NOTEBOOK_MIME`) and tests/test_notebooks.py, which executes it, compares them;
  a test that computes a figure anyway passes it to `stale` (tests/test_export.py, test_selection.py,
  test_logs.py, test_steps.py).
- `PROSE`: figures a notebook's own text quotes (its markdown cells), from the values it emits as
  for `EMITTED`; tests/test_notebooks.py compares them with that text when it executes the notebook.
- `RECORDED`: figures of benchmarks that run for minutes, compared with the last run of the command
  line kept in benchmarks/records/ (benchmarks/_record.py writes it; tests/test_readme.py compares
  and names the run's commit and time): the figures of the last run, not recomputed by the suite.

Figures the README takes from other benchmarks (timings, blind checks of many cases) name their
script beside them (``python benchmarks/NAME.py`` prints them); they are in none of these lists:
`UNRECORDED` names them (``--list`` prints them too).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: The README lines whose output the figures are read from: (source, command, the file it is kept in).
SOURCES = {
    "model": ("tapeid model --r1 0.013 --r2 0.019 --json", "model.json"),
    "fit": ("tapeid identify datasets/paper-fig4 --json > fit.json", "fit.json"),
    "tune": ("tapeid tune design/tune.toml --plant fit.json -o tuned.toml", "tune.txt"),
    "diagnosis": ("tapeid diagnose datasets/paper-fig4 --json", "diagnose.json"),
    "robust": ("tapeid tune design/tune.toml --plant fit.json --robust 0.95 -o tuned-robust.toml", "tune-robust.txt"),
}


@dataclass(frozen=True)
class Figure:
    """One quoted figure: ``pattern`` (one match in README.md, a group per number) and ``today``,
    the same numbers from the outputs (``{source: text}``)."""

    name: str
    source: str
    pattern: str
    today: Callable[[dict], list]  # numbers, or words compared exactly
    commands: tuple[str, ...] = ()  # a recorded figure's benchmark command lines


def _fit(out: dict) -> dict:
    return json.loads(out["fit"])


def _param(out: dict, name: str, key: str = "value") -> float:
    return _fit(out)["params"][name][key]


def _diag(out: dict) -> dict:
    return json.loads(out["diagnosis"])


def margin_rows(text: str, title: str) -> list[dict]:
    """The rows of one margin table printed by ``tapeid tune`` (``title``: its first words)."""
    rows, inside = [], False
    for line in text.splitlines():
        if line.startswith(title):
            inside = True
            continue
        if inside:
            parts = line.split()
            if not parts or parts[0] == "closed":
                break
            if parts[0] == "case":
                continue
            # case (may hold spaces), loop, radius (may hold spaces), w_c, PM, GM, Ms, disk
            nums = parts[-5:]
            rows.append({"line": line, "loop": next(p for p in parts if p.endswith("_loop")),
                         "nominal": parts[0] == "nominal", "radius": line.split("_loop", 1)[1][:15].strip(),
                         "w_c": float(nums[0]), "pm": float(nums[1]), "gm": float(nums[2]),
                         "ms": float(nums[3])})
    if not rows:
        raise ValueError(f"tapeid tune's output has no table '{title}'")
    return rows


def _tension(out: dict, title: str) -> list[dict]:
    """The nominal tension-loop rows at reel 1 empty, mid, full (the order tapeid tune prints)."""
    rows = [r for r in margin_rows(out["tune"], title) if r["nominal"] and r["loop"] == "tension_loop"]
    if len(rows) != 3:
        raise ValueError(f"expected the tension loop at three radii in '{title}', found {len(rows)} rows")
    return rows


def _crossovers(out: dict, title: str) -> list[float]:
    return [r["w_c"] for r in _tension(out, title)]


def _pm_range(out: dict, title: str) -> list[float]:
    pm = [r["pm"] for r in _tension(out, title)]
    return [min(pm), max(pm)]


START, TUNED = "start design", "tuned design"


def _residuals(out: dict, model: str) -> list[dict]:
    """The channels of the residual tests of ``model`` ("nominal" or "final": the chain's)."""
    return _diag(out)["residual_tests"][model]["channels"]


def robust_summary(text: str) -> dict:
    """What ``tapeid tune --robust`` prints of its region: ``{corners, rounds, half_widths: {name: value},
    loops: {loop: {nominal: (pm, gm, ms), worst: (pm, gm, ms)}}}``."""
    head = re.search(r"confidence region \((\d+) corners at every radius, (\d+) tuning round\(s\); half-widths (.*)\):",
                     text)
    if head is None:
        raise ValueError("tapeid tune --robust's output has no line 'over the fit's ... confidence region'")
    widths = dict((k, float(v)) for k, v in (w.rsplit(" ", 1) for w in head.group(3).split(", ")))
    loops, loop = {}, None
    for line in text[head.end():].splitlines()[2:]:  # past the line's end and the table's header
        parts = line.split()
        if parts and parts[0].endswith("_loop"):
            loop, parts = parts[0], parts[1:]
        if loop is None or not parts or parts[0] not in ("nominal", "worst"):
            break
        loops.setdefault(loop, {})[parts[0]] = tuple(float(x) if x != "—" else math.nan for x in parts[1:4])
    return {"corners": int(head.group(1)), "rounds": int(head.group(2)), "half_widths": widths, "loops": loops}


def _robust_row(out: dict) -> list:
    r, fit = robust_summary(out["robust"]), _fit(out)["params"]
    tl = r["loops"]["tension_loop"]
    rel = [100 * r["half_widths"][n] / fit[n]["value"] for n in ("K", "D", "tau", "sensor_lag.tau", "amplifier_lag.tau")]
    return [*rel, "the nominal design" if r["rounds"] == 1 else f"{r['rounds']} rounds", r["corners"],
            tl["worst"][0], tl["nominal"][0], tl["worst"][1], tl["nominal"][1], tl["worst"][2], tl["nominal"][2]]


def _model(out: dict) -> dict:
    return json.loads(out["model"])


FIGURES = [
    Figure("the model's tension mode: damped and natural frequency [Hz]", "model",
           r"poles at (\d+\.\d+) Hz \(natural frequency (\d+\.\d+) Hz\)",
           lambda o: [max(p[1] for p in _model(o)["poles"]) / (2 * math.pi), _model(o)["tension_pole_hz"]]),
    Figure("the model's |u2->T| peak [Hz], lags at the mode [deg]", "model",
           r"\\\|u2->T\\\| peak (\d+\.\d) Hz, lag (\d+\.\d)° / (\d+\.\d)° \(u1->T / u2->T\)",
           lambda o: [_model(o)["peak_hz"], *(_model(o)["channels_at_mode"][c]["lag_deg"] for c in ("u1->T", "u2->T"))]),
    Figure("the API example's tension pole [Hz]", "model", r"tension_pole_hz\)\s+# (\d+\.\d): the tension pole",
           lambda o: [_model(o)["tension_pole_hz"]]),
    Figure("fitted K and its standard error", "fit", r"K (\d+\.\d) ± (\d+\.\d) N/m \(600 for small",
           lambda o: [_param(o, "K"), _param(o, "K", "se")]),
    Figure("K's Fisher and between-runs errors", "fit", r"Fisher error (\d+\.\d+), between runs (\d+\.\d+)",
           lambda o: [_param(o, "K", "se_fisher"), _param(o, "K", "se_runs")]),
    Figure("fitted delay and lags [ms]", "fit",
           r"tau (\d+\.\d+) ms \(2\), sensor lag (\d+\.\d+) ms \(6\), amplifier lag (\d+\.\d+) ms \(3\)",
           lambda o: [1e3 * _param(o, n) for n in ("tau", "sensor_lag.tau", "amplifier_lag.tau")]),
    Figure("the fit's 2V/nu", "fit", r"2V/nu (\d+\.\d+), adequate",
           lambda o: [_fit(o)["adequacy"]["chi2_ratio"]]),
    Figure("fitted tension mode and its lag", "fit", r"fitted mode (\d+\.\d) Hz, (\d+\.\d)°",
           lambda o: [_fit(o)["tension_mode_hz"], _fit(o)["phase_lag_at_mode_deg"]]),
    Figure("the API example's K", "fit", r"\{'K': (\d+\.\d), \.\.\.\}", lambda o: [_param(o, "K")]),
    Figure("the paper's design on the fit: crossovers [rad/s]", "tune",
           r"paper's design re-evaluated: (\d+) / (\d+) / (\d+) rad/s", lambda o: _crossovers(o, START)),
    Figure("the paper's design on the fit: PM range [deg]", "tune",
           r"reel 1 empty / mid / full, PM (\d+)-(\d+)°; tuned", lambda o: _pm_range(o, START)),
    Figure("tuned crossovers [rad/s]", "tune", r"tuned: (\d+) / (\d+) / (\d+) rad/s",
           lambda o: _crossovers(o, TUNED)),
    Figure("tuned PM range, least GM, largest Ms", "tune",
           r"tuned: [^|]*?PM (\d+)-(\d+)°, GM >= (\d+\.\d+) dB, Ms <= (\d+\.\d+) dB",
           lambda o: [*_pm_range(o, TUNED), min(r["gm"] for r in _tension(o, TUNED)),
                      max(r["ms"] for r in _tension(o, TUNED))]),
    Figure("robust tuning over paper-fig4's 95 % region: half-widths [%], corners, worst and nominal PM, GM, Ms", "robust",
           r"paper-fig4's region \(K ± (\d\.\d+) %, D ± (\d\.\d+) %, tau ± (\d\.\d) %, lags ± (\d\.\d) / (\d\.\d) %\): "
           r"(the nominal design) holds at its (\d+) corners x 3 radii, worst PM (\d+\.\d)° \(nominal (\d+\.\d)°\), "
           r"GM (\d+\.\d+) dB \((\d+\.\d+)\), Ms (\d+\.\d+) dB \((\d+\.\d+)\)", _robust_row),
    Figure("the diagnosis's chain of effects", "diagnosis", r"diagnosed \| [^|]* \| chain ([a-z_, ]+); misfit",
           lambda o: [", ".join(_diag(o)["chain"]["effects"])]),
    Figure("the diagnosis: misfit before and after the chain, its shrink [%]", "diagnosis",
           r"misfit (\d+) -> (\d+\.\d+) \(shrink (\d+\.\d) %\)",
           lambda o: [_diag(o)["chain"]["misfit_before"], _diag(o)["chain"]["misfit_after"],
                      100 * _diag(o)["chain"]["shrink"]]),
    Figure("the chain's residuals: Ljung-Box p, least independence p", "diagnosis",
           r"residual white \(Ljung-Box p (\d\.\d+)\) and independent of the injection \(p >= (\d\.\d+)\)",
           lambda o: [min(c["whiteness"]["p_value"] for c in _residuals(o, "final") if c["whiteness"]),
                      min(c["independence"]["p_value"] for c in _residuals(o, "final"))]),
    Figure("the nominal model's least independence S (in hundreds), dof", "diagnosis",
           r"the nominal model's not \(S > (\d+)00, dof (\d+)\)",
           lambda o: [min(c["independence"]["statistic"] for c in _residuals(o, "nominal")) // 100,
                      _residuals(o, "nominal")[0]["independence"]["dof"]]),
]


def _emitted(out: dict, source: str) -> dict:
    """The values ``source`` emitted: a dict, or its JSON text."""
    values = out[source]
    return json.loads(values) if isinstance(values, str) else values


def emitted(name: str, source: str, pattern: str, *keys: str, words: Callable[[dict], list] | None = None) -> Figure:
    """A figure whose numbers a notebook or a test emits as data (``keys`` of its values, in the
    pattern's order); ``words``: words computed from the values instead, compared exactly."""
    if words is not None:
        return Figure(name, source, pattern, lambda o: words(_emitted(o, source)))
    return Figure(name, source, pattern, lambda o: [_emitted(o, source)[k] for k in keys])


#: The figures the README takes from the notebooks and the tests, each emitted by its source as
#: data and compared there with README.md: a notebook displays ``{key: value}`` under the MIME type
#: `NOTEBOOK_MIME` (tests/test_notebooks.py collects them when it executes the notebook), a test
#: passes the values it computed anyway to `stale` (the test named in the source).
NOTEBOOK_MIME = "application/vnd.tapeid.readme+json"
EMITTED = [
    emitted("Fig. 3: linear model against the nonlinear simulation, 1-100 Hz [dB, deg]", "notebooks/01-model.ipynb",
            r"1-100 Hz \| agree \| within (\d\.\d+) dB, (\d\.\d+)°", "linear_vs_nonlinear_db",
            "linear_vs_nonlinear_deg"),
    emitted("Fig. 4 measured: resonance [Hz] and lag [deg], u1->T / u2->T", "notebooks/02-lab.ipynb",
            r"`paper-fig4`: (\d+\.\d) / (\d+\.\d) Hz, (\d+)° / (\d+)° \(u1->T / u2->T\)",
            "fig4_peak_u1T_hz", "fig4_peak_u2T_hz", "fig4_lag_u1T_deg", "fig4_lag_u2T_deg"),
    emitted("the paper's design on the calibrated plant: tension loop", "notebooks/02-lab.ipynb",
            r"(\d+) rad/s with a tension-sensor gain of (\d\.\d+) V/N: PM (\d+\.\d)°, GM (\d+\.\d) dB, Ms (\d+\.\d) dB",
            "tension_loop_crossover_rad_s", "tension_sensor_gain_v_per_n", "tension_loop_pm_deg", "tension_loop_gm_db",
            "tension_loop_ms_db"),
    emitted("the paper's design on the calibrated plant: velocity loop", "notebooks/02-lab.ipynb",
            r"\| ~36 rad/s \| (\d+\.\d) rad/s, PM (\d+\.\d)°", "velocity_loop_crossover_rad_s", "velocity_loop_pm_deg"),
    emitted("start-up at three radii: settling [ms], peak tension [N]", "notebooks/02-lab.ipynb",
            r"\| met \| (\d+)-(\d+) ms at three radii, peak (\d\.\d+) N", "startup_settle_min_ms",
            "startup_settle_max_ms", "startup_peak_n"),
    emitted("start-up at three radii: never slack", "notebooks/02-lab.ipynb", r"peak \d\.\d+ N, (never slack)",
            words=lambda v: ["never slack" if v["startup_least_n"] > 0 else f"slack (least {v['startup_least_n']:.3f} N)"]),
    emitted("the spring of the Fig. 4 recipe at 10 % and 5 % tension std [N/m]", "notebooks/03-identification.ipynb",
            r"at 10 % and 5 % std (\d+\.\d) and (\d+\.\d)\)", "K_at_10pct_std", "K_at_5pct_std"),
    emitted("ARC: the searched phases [deg]", "notebooks/06-ripple-and-faults.ipynb",
            r"found on the lab: (-?\d+) / (-?\d+) deg\)", "searched_phi1_deg", "searched_phi2_deg"),
    emitted("ARC, the paper's procedure: std and lines [%, dB]", "notebooks/06-ripple-and-faults.ipynb",
            r"with its k = 0\.06: (-\d+) %, lines (-\d+) / (-\d+) dB \(2-4 s\)", "procedure_std_pct",
            "procedure_line1_db", "procedure_line2_db"),
    emitted("ARC, the paper's numbers: std and lines [%, dB]", "notebooks/06-ripple-and-faults.ipynb",
            r"44 / 180 deg on this plant: (-\d+) %, (-\d+) / (-\d+) dB", "numbers_std_pct", "numbers_line1_db",
            "numbers_line2_db"),
    Figure("ARC, automatic phases: std, lines [%, dB], least over a reel [%]", "notebooks/06-ripple-and-faults.ipynb",
           r"automatic phases: (-\d+) %, lines (-\d+) / (-\d+) dB, >= (\d+) % over a whole reel",
           lambda o: [*(_emitted(o, "notebooks/06-ripple-and-faults.ipynb")[k] for k in
                        ("automatic_std_pct", "automatic_line1_db", "automatic_line2_db")),
                      _at_least(_emitted(o, "notebooks/06-ripple-and-faults.ipynb")["automatic_least_over_reel_pct"], 80)]),
    emitted("structure selection on the selection set: right structures, parameters within, tolerances, quiet gate",
            "tests/test_selection.py",
            r"right structure (\d+)/(\d+), (every) parameter within K (\d+) %, delays (\d\.\d) ms, lags (\d+) %, "
            r"ratio (\d+) %; adequacy gate quiet on (all \d+)",
            words=lambda v: [v["right"], v["cases"], "every" if v["within"] == v["cases"] else f"{v['within']}/{v['cases']}",
                             v["K_tol_pct"], v["delay_tol_ms"], v["lag_tol_pct"], v["ratio_tol_pct"],
                             f"all {v['cases']}" if v["quiet"] == v["cases"] else f"{v['quiet']} of {v['cases']}"]),
    emitted("logs of a plain spring: K and its error, the truth [N/m]",
            "tests/test_logs.py::test_startups_of_a_plain_spring_give_k_and_no_air_film",
            r"a plain spring \(the Fig\. 4 plant without its air film\): K (\d+) ± (\d+) N/m \((\d+); (within \d+ %), "
            r"one seed\), lags and delay (within \d+ %), (no film)",
            words=lambda v: [v["K"], v["se"], v["K_true"], _within(100 * (v["K"] / v["K_true"] - 1), 2),
                             _within(v["worst_timing_error_pct"], 3),
                             "no film" if not v["film"] else "a film"]),
    emitted("logs of the Fig. 4 plant: the film's likelihood ratio and threshold, K_eff and its error [N/m], its bound [%]",
            "tests/test_logs.py::test_time_domain_fit_of_startup_and_steady_runs",
            r"the air film chosen \(likelihood ratio (\d+), threshold (\d+\.\d)\), K_eff (\d+) ± (\d+) N/m "
            r"\(600: its own bound is (\d+) %", "lr", "threshold", "K_eff", "se", "bound_pct"),
    emitted("a step log of the Fig. 4 plant, one run (seed 2): the spring at 5 m/s and its error [N/m]",
            "tests/test_steps.py::test_a_lab_step_log_identifies_k_eff_at_the_operating_speed",
            r"run alone gives the spring at 5 m/s as (\d+\.\d) \+- (\d+\.\d) N/m \(K_eff 600;", "K", "se"),
    emitted("two start-ups and a steady run with one step run added: K_eff and its error [N/m]",
            "tests/test_steps.py::test_fig4_startups_and_a_steady_run_with_a_step_log_added",
            r"with one step run added they give (\d+\.\d) \+- (\d+\.\d),", "K", "se"),
    emitted("generator2 playing one step run: K_eff and its error [N/m]",
            "tests/test_steps.py::test_generator2_playing_the_schedule_gives_its_k_eff",
            r"on generator2 \(K_eff 800\) one run gives (\d+\.\d) \+-\s+(\d+\.\d) N/m", "K", "se"),
    emitted("robust tuning with a logs-only spring (K ± 10 %): rounds, worst PM, GM, Ms, crossovers [rad/s]",
            "tests/test_tune.py::test_robust_tuning_on_a_wide_spring_costs_crossover_and_holds_the_goals",
            r"a logs-only spring \(K ± 10 %\): (\w+ rounds?), worst PM (\d+\.\d)°, GM (\d+\.\d+) dB, Ms (\d+\.\d+) dB, "
            r"at the cost of bandwidth \((\d+) / (\d+) / (\d+) rad/s\)",
            words=lambda v: [{1: "one round", 2: "two rounds", 3: "three rounds"}.get(v["rounds"], f"{v['rounds']} rounds"),
                             v["worst_pm"], v["worst_gm"], v["worst_ms"], *v["crossovers"]]),
    emitted("the exported C step against the Python runtime: largest difference [V]", "tests/test_export.py",
            r"noise-injection runs of `paper-fig4` is within (\d\.\de-\d) V of the Python runtime's", "largest_v"),
    emitted("bench_export.py: largest difference of the C step's command, overall and per run [V]", "tests/test_export.py",
            r"runtime's: (\d\.\de-\d) V \((\d\.\de-\d), (\d\.\de-\d), (\d\.\de-\d), (\d\.\de-\d), (\d\.\de-\d) per run\)",
            "largest_v", "run_0_v", "run_1_v", "run_2_v", "run_3_v", "run_4_v"),
    emitted("encoder disconnected: detection [ms], tension during the stop [N]", "notebooks/06-ripple-and-faults.ipynb",
            r"observer trips (\d+) ms after, two-step stop, tension within (\d\.\d+)-(\d\.\d+) N",
            "encoder_detected_after_ms", "encoder_stop_least_n", "encoder_stop_most_n"),
]


#: The figures a notebook's text quotes (its markdown cells), from the values it emits; each pattern
#: must match that notebook's markdown exactly once (`prose`, `stale_prose`).
PROSE = [
    Figure("ARC phase search: the lab's boundaries off the model's region, reel 2 and reel 1's lower [deg]; "
           "reel 1's upper inside it [deg]", "notebooks/06-ripple-and-faults.ipynb",
           r"On reel 2 the lab's boundaries fall within (\d+)° of the model's region; on reel 1 the lower one within "
           r"(\d+)° and the\s+upper one (\d+)° inside it",
           lambda o: [_at_most(_emitted(o, "notebooks/06-ripple-and-faults.ipynb")["arc_reel2_off_model_deg"], 5),
                      _at_most(_emitted(o, "notebooks/06-ripple-and-faults.ipynb")["arc_reel1_lower_off_model_deg"], 5),
                      _emitted(o, "notebooks/06-ripple-and-faults.ipynb")["arc_reel1_upper_inside_model_deg"]]),
    emitted("ARC: the paper's phi_1 = 44 deg from the searched phase [deg]", "notebooks/06-ripple-and-faults.ipynb",
            r"φ₁ = 44° is (\d+)° from the searched phase", "arc_paper_phi1_off_searched_deg"),
]

RECORDS = ROOT / "benchmarks" / "records"


def load_records(folder: Path = RECORDS) -> dict:
    """``{"bench_x.py ARGS": run}`` of every run kept in ``folder`` (benchmarks/_record.py writes them)."""
    out = {}
    for path in sorted(folder.glob("*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        for args, run in doc["runs"].items():
            out[f"{path.stem}.py {args}".strip()] = run
    return out


def _dig(run: dict, path: str):
    if path.startswith("@"):  # the run's own field (``@load_1min``: the machine's load it saw), not a figure
        return run[path[1:]]
    value = run["figures"]
    for key in path.split("|"):
        value = value[key]
    return value


def recorded(name: str, pattern: str, *items: tuple[str, str], words: Callable[[list], list] | None = None) -> Figure:
    """A figure of a benchmark's last recorded run: ``items`` are ``(command, path)``, the command
    line as ``bench_x.py ARGS`` and the figure's keys joined by ``|`` (``"6 film|K"``; ``"@load_1min"``: the
    run's load average, which the README states beside a timing); ``words``
    turns the values into what is compared (signs, bounds)."""
    def today(out: dict) -> list:
        runs = out["benchmarks"]
        missing = [cmd for cmd, _ in items if cmd not in runs]
        if missing:
            raise ValueError(f"figure '{name}': no recorded run of {', '.join(missing)} in benchmarks/records/ "
                             f"(run python benchmarks/{missing[0]} and commit its record)")
        values = [_dig(runs[cmd], path) for cmd, path in items]
        return words(values) if words else values
    return Figure(name, "benchmarks", pattern, today, tuple(dict.fromkeys(cmd for cmd, _ in items)))


#: bench_tune.py's run the README quotes (tasks 1-3: no multi-start search, no lab run)
TUNE = "bench_tune.py --starts 0 --no-lab"

#: bench_fit.py's Monte-Carlo run the README quotes (its number of realisations is in the README's row)
FIT_MC = "bench_fit.py --mc 200"

#: The figures the README takes from benchmarks that run for minutes: compared with the last run of
#: each command line kept in benchmarks/records/ (not recomputed here; the check names the run's
#: commit and time). Timings are figures of that run's machine and load.
RECORDED = [
    recorded("bench_steps.py: one step run at seeds 5 and 7, the spring and its error [N/m]",
             r"seeds 5, 7: (\d+\.\d) \+- (\d+\.\d), (\d+\.\d) \+- (\d+\.\d)\)",
             ("bench_steps.py --seed 5 --only lab", "lab|K"), ("bench_steps.py --seed 5 --only lab", "lab|se"),
             ("bench_steps.py --seed 7 --only lab", "lab|K"), ("bench_steps.py --seed 7 --only lab", "lab|se")),
    recorded("bench_steps.py: the default two step runs (seed 7), the spring and its error [N/m]",
             r"the default two runs (\d+\.\d) \+- (\d+\.\d) \(seed 7\)",
             ("bench_steps.py --seed 7 --runs 2 --only lab", "lab|K"),
             ("bench_steps.py --seed 7 --runs 2 --only lab", "lab|se")),
    recorded("bench_steps.py: start-ups, a steady run and two step runs: K_eff, error [N/m], its error [%, se]",
             r"with two (\d+\.\d) \+- (\d+\.\d) \((-?\d+\.\d) %, (\d+\.\d) standard errors",
             *(("bench_steps.py --runs 2 --only fig4+steps", f"fig4+steps|{k}") for k in ("K", "se", "error_pct",
                                                                                          "error_in_se")),
             words=lambda v: [v[0], v[1], v[2], abs(v[3])]),
    recorded("bench_logs.py: six and twelve start-ups, K_eff and its error [N/m]",
             r"six and twelve start-ups: (\d+) ± (\d+), (\d+) ± (\d+);",
             *(("bench_logs.py", f"{n} film|{k}") for n in (6, 12) for k in ("K", "se"))),
    recorded("bench_logs.py: K_eff, its error [N/m] and error [%] with 2 / 6 / 12 start-ups; identify [s]",
             r"2 / 6 / 12 start-ups: K_eff (\d+) ± (\d+) \(([+-]?\d+) %\), (\d+) ± (\d+) \(([+-]?\d+) %\), "
             r"(\d+) ± (\d+) \(([+-]?\d+) %\); `identify` (\d+) / (\d+) / (\d+) s",
             *(("bench_logs.py", f"{n} film|{k}") for n in (2, 6, 12) for k in ("K", "se", "error_pct")),
             *(("bench_logs.py", f"{n} film|identify_s") for n in (2, 6, 12))),
    recorded("bench_logs.py's baseline: the plain spring with 2 / 6 / 12 start-ups [N/m, %]",
             r"\(K 2010 N/m\): (\d+) ± (\d+) \(([+-]?\d+\.\d) %\), (\d+) ± (\d+) \(([+-]?\d+\.\d) %\), "
             r"(\d+) ± (\d+) \(([+-]?\d+\.\d) %\)",
             *(("bench_logs.py", f"{n} plain|{k}") for n in (2, 6, 12) for k in ("K", "se", "error_pct"))),
    recorded("bench_logs_set.py: datasets within 3 se, parameters within 3 se, identifiable within tolerance, both; "
             "wall [s]",
             r"every reported parameter within 3 se on (\d+)/(\d+) datasets \(\d+ %; the issue asks 95 %\), "
             r"(\d+)/(\d+) parameters; called identifiable and within tolerance (\d+)/(\d+) .*?; both (\d+)/\d+; "
             r"(\d+) crash(?:es)?; (\d+) s wall for the 25 fits",
             *(("bench_logs_set.py", k) for k in ("within_se", "datasets", "parameters_within_se", "parameters",
                                                  "identifiable_within", "identifiable", "passed", "crashes",
                                                  "wall_s"))),
    recorded("bench_simulate.py: tapeid's wall time [s], realtime factor, error; the load; the baseline's time [s] and factor",
             r"\| (\d\.\d+) s, (\d+)x realtime, error (\d\.\de-\d) vs CVODES \(load (\d+\.\d) on 2 cores\) \| "
             r"`solve_ivp` on a numpy RHS: (\d+\.\d) s, (\d+\.\d)x realtime \|",
             *(("bench_simulate.py", k) for k in ("tapeid_s", "tapeid_realtime_x", "tapeid_error", "@load_1min",
                                                  "baseline_s", "baseline_realtime_x"))),
    recorded("bench_frf.py: instrumented and direct LPM [ms], the load; the per-line loop [ms]",
             r"\| (\d+) ms instrumented, (\d+) ms direct \(load (\d+\.\d) on 2 cores\) \| per-line loop: (\d+) ms \|",
             *(("bench_frf.py", k) for k in ("instrumented_ms", "direct_ms", "@load_1min", "baseline_ms"))),
    recorded("bench_lab.py: start-up [ms] and noise injection [s] with their realtime factors, the load; the Python loop [s]",
             r"\| (\d+\.\d) ms \((\d+)x realtime\) / (\d\.\d+) s \((\d+)x\) \(load (\d+\.\d) on 2 cores\) \| "
             r"Python loop over `solve_ivp`: (\d+\.\d) s / (\d+) s \|",
             ("bench_lab.py", "startup_s"), ("bench_lab.py", "startup_realtime_x"), ("bench_lab.py", "noise_injection_s"),
             ("bench_lab.py", "noise_injection_realtime_x"), ("bench_lab.py", "@load_1min"),
             ("bench_lab.py", "startup_baseline_s"), ("bench_lab.py", "noise_injection_baseline_s"),
             words=lambda v: [1e3 * v[0], *v[1:]]),
    recorded("bench_diagnose.py speed: one diagnosis [s], the load; its chain",
             r"three effects\); blind checks of 24 cases[^|]*\| (\d+\.\d) s \(load (\d+\.\d) on 2 cores; target 15 s; "
             r"chain ([a-z_, ]+)\);",
             ("bench_diagnose.py speed", "diagnose_s"), ("bench_diagnose.py speed", "@load_1min"),
             ("bench_diagnose.py speed", "chain"), words=lambda v: [v[0], v[1], ", ".join(v[2])]),
    recorded("bench_excite.py: excite and the design [s], periodic FRF of 20 / 40 periods [ms], the load; variance "
             "ratios (least-most over the four channels) and tensions [N]; tapeid model [s], the LPM [ms], noise's tension [N]",
             r"\| (\d+\.\d) s \(in-process design (\d\.\d+) s\) / (\d+\.\d) / (\d+\.\d) ms \(load (\d+\.\d) on 2 cores\) / "
             r"designed for a tension std of 20 % \(the lab's noise-injection convention\): (\d+\.\d)-(\d+\.\d)x lower on the "
             r"four channels; designed to keep the tension inside \+-20 % \((\d\.\d+)-(\d\.\d+) N on the lab\): "
             r"(\d\.\d)-(\d\.\d)x against that noise, (\d+\.\d)-(\d+)x against a noise injection scaled to the same "
             r"tension peak \(std (\d\.\d) %\) \| `tapeid model`: (\d+\.\d) s / noise-injection LPM FRF of 20 x 1024: (\d+) ms / "
             r"noise injection 20 x 1024, its tension (\d\.\d+)-(\d\.\d+) N \|",
             *(("bench_excite.py", k) for k in ("excite_s", "design_s", "periodic_20_ms", "periodic_40_ms", "@load_1min",
                                                "std ratios", "peak tension_n", "peak ratios",
                                                "peak, noise at the same peak ratios", "same_peak_noise_std_pct",
                                                "model_s", "lpm_ms", "noise_tension_n")),
             words=lambda v: [*v[:5], min(v[5].values()), max(v[5].values()), *v[6], min(v[7].values()),
                              max(v[7].values()), min(v[8].values()), max(v[8].values()), *v[9:12], *v[12]]),
    recorded("bench_collect.py: tests; the loads; pytest's collection and CPU [s] without and with the bytecode cache, "
             "this tree and the baseline",
             r"--collect-only -q` \((\d+) tests\), fresh copies of both trees, in turns \(a shared machine: load (\d+\.\d) / "
             r"(\d+\.\d) on 2 cores\) \| (\d+\.\d) s pytest / (\d+\.\d) s CPU with `PYTHONDONTWRITEBYTECODE=1` \(every run "
             r"rewrites the tests' asserts\); (\d+\.\d) s / (\d+\.\d) s CPU with the bytecode cache \(`--bytecode`\); no heavy "
             r"library imported \(tests/test_house.py\) \| 0725c05 \(issue 22, (\d+) tests\): (\d+\.\d) s / (\d+\.\d) s CPU; "
             r"(\d+\.\d) s / (\d+\.\d) s CPU \|",
             ("bench_collect.py", "this tree|tests"), ("bench_collect.py", "@load_1min"),
             ("bench_collect.py --bytecode", "@load_1min"),
             *((c, f"this tree|{k}") for c in ("bench_collect.py", "bench_collect.py --bytecode") for k in ("pytest_s", "cpu_s")),
             ("bench_collect.py", "baseline|tests"),
             *((c, f"baseline|{k}") for c in ("bench_collect.py", "bench_collect.py --bytecode")
               for k in ("pytest_s", "cpu_s"))),
    recorded("bench_tune.py tasks 1-2: the spec's tuning CPU and wall [s], the load, iterations, nominal case CPU [s], "
             "the convex layer [s], the tuned crossover [rad/s]; the previous NLP's CPU [s], iterations, nominal case CPU [s]",
             r"\| (\d+\.\d) s CPU \((\d+\.\d) s wall, load (\d+\.\d) on 2 cores\), (\d+) iterations of the chosen start "
             r"\(nominal case only: (\d+\.\d) s CPU\); convex layer (\d\.\d+)-(\d\.\d+) s; tuned (\d+\.\d) rad/s "
             r"\(`--starts 0 --no-lab`\);[^|]*\| the previous NLP rebuilt in the same run: (\d+\.\d) s CPU, (\d+) iterations "
             r"\(nominal case only: (\d+\.\d) s CPU\)",
             *((TUNE, k) for k in ("spec now|cpu_s", "spec now|wall_s", "@load_1min", "spec now|iterations",
                                   "nominal now|cpu_s", "convex_s", "spec now|tension_crossover_rad_s", "spec baseline|cpu_s",
                                   "spec baseline|iterations", "nominal baseline|cpu_s")),
             words=lambda v: [*v[:5], min(v[5]), max(v[5]), *v[6:]]),
    recorded("bench_fit.py: the engine's fit and build [s], the load; the retired fitter's [s]; same estimates",
             r"\| (\d\.\d+) s / (\d+\.\d) s \(load (\d+\.\d) on 2 cores\) \| the retired `FrequencyDomainFit`, run from "
             r"its last commit \(`benchmarks/_baseline.py`\): (\d\.\d+) s / (\d+\.\d) s per parameter list; (same estimates) \|",
             *((FIT_MC, k) for k in ("fit_s", "build_s", "@load_1min", "baseline_fit_s", "baseline_build_s", "K",
                                     "baseline_K")),
             words=lambda v: [*v[:5], "same estimates" if abs(v[5] / v[6] - 1) < 1e-4 else f"K {v[5]:.6g} / {v[6]:.6g}"]),
    recorded(f"{FIT_MC}: variance / CRLB and se^2 / CRLB of K, D, tau (known, then estimated covariance); "
             "the theory's factors; tau's bias [us, CRLB sd]",
             r"\| (\d\.\d+), (\d\.\d+), (\d\.\d+); (\d\.\d+), (\d\.\d+), (\d\.\d+) \(known noise covariance\); "
             r"(\d\.\d+), (\d\.\d+), (\d\.\d+); (\d\.\d+), (\d\.\d+), (\d\.\d+) \(covariance of 74 dof, theory "
             r"(\d\.\d+); (\d\.\d+)\); tau's mean (\d\.\d) us short of the truth \(the two lags held at their neutral "
             r"1 us, (\d\.\d) standard errors at this 3 % noise\)",
             *((FIT_MC, f"mc|{c}|{p}|{k}") for c in ("known", "estimated") for k in ("var_over_crlb", "se2_over_crlb")
               for p in ("K", "D", "transport_delay.tau")),
             (FIT_MC, "mc|theory_var_x"), (FIT_MC, "mc|theory_se2_x"),
             (FIT_MC, "mc|known|transport_delay.tau|mean_minus_truth"), (FIT_MC, "mc|known|transport_delay.tau|crlb_sd"),
             words=lambda v: [*v[:14], -1e6 * v[14], -v[14] / v[15]]),
    recorded("bench_identify.py: tapeid identify paper-fig4 automatic / fixed / a second dataset in the same process, "
             "import + load [s], the automatic run's peak [MB], the load; the previous engine [s, MB]",
             r"\| (\d+\.\d) s / (\d+\.\d) s / (\d+\.\d) s; (\d\.\d+) s; peak (\d+) MB \(load (\d+\.\d) on 2 cores; "
             r"targets 8 / 3 / 2 s, 1\.5 s, 600 MB\) \| the previous engine \(`FrequencyDomainFit`, one build per "
             r"structure, run from its last commit\) in the same run: (\d+\.\d) s, (\d+) MB \|",
             *(("bench_identify.py", k) for k in ("automatic|wall_s", "fixed|wall_s", "second_in_process|wall_s",
                                                  "import|wall_s", "automatic|peak_mb", "@load_1min",
                                                  "baseline|wall_s", "baseline|peak_mb"))),
]


#: bench_diagnose.py's blind checks the README quotes (seed 1, 24 cases, two workers)
BLIND = "bench_diagnose.py blind --cases 24 --seed 1 --generator {} --jobs 2"
LAB_COMBOS, G2_COMBOS = BLIND.format("lab --combos"), BLIND.format("generator2 --combos")
G2_OUTSIDE = BLIND.format("generator2 --outside --nulls 8")
LAB_POINTS, G2_POINTS = BLIND.format("lab --points --nulls 8"), BLIND.format("generator2 --points")
#: the parameters the README states apart from the others' largest error
APART = ("coulomb_friction.C", "reel_eccentricity.e")


def _blind_errors(errors: dict) -> list[float]:
    """[largest error of the parameters but `APART`, then each of `APART`] [%] of one blind check."""
    return [100 * max(v for k, v in errors.items() if k not in APART), *(100 * errors[k] for k in APART)]


def _none(count: int) -> str:
    return "none" if count == 0 else str(count)


#: bench_suite.py's run the README quotes (both selections: the same tests and the whole suites)
SUITE = "bench_suite.py --whole"

TUNE_ROBUST, TUNE_CHECK, WIDE = "bench_tune.py --robust", "bench_tune.py --check", "the fit, standard errors x 10"
#: the rows of `--check` the README quotes (not `TUNED`/`START`: those are tapeid tune's tables)
CHECK_TUNED, CHECK_PAPER = "tuned, 3 NLP starts", "paper's design"

RECORDED += [
    recorded("bench_diagnose.py: the combos' blind checks, lab and generator2: right, cases, wall [s]; parameters' "
             "largest errors [%]; delays told",
             r"combos exactly right (\d+)/(\d+) on the lab \((\d+) s\) and (\d+)/(\d+) on generator2 \((\d+) s\), "
             r"their parameters within (\d+\.\d) % and (\d+\.\d) % but Coulomb friction \((\d+\.\d) %, (\d+\.\d) %\) "
             r"and the eccentricity \((\d+\.\d) %, (\d+\.\d) %; the lab's miss[^)]*\), "
             r"delays told apart (\d+)/(\d+) and (\d+)/(\d+);",
             *((c, k) for c in (LAB_COMBOS, G2_COMBOS) for k in ("tables|combos|correct", "tables|combos|n", "wall_s")),
             (LAB_COMBOS, "parameter_errors"), (G2_COMBOS, "parameter_errors"),
             *((c, k) for c in (LAB_COMBOS, G2_COMBOS) for k in ("tables|delays|correct", "tables|delays|n")),
             words=lambda v: [*v[:6], *(x for pair in zip(_blind_errors(v[6]), _blind_errors(v[7])) for x in pair),
                              *v[8:]]),
    recorded("bench_diagnose.py: outside the library and nulls (generator2): right, cases, nulls, wall [s]",
             r"outside the library (\d+)/(\d+) unexplained with the band and path, nulls (\d+)/(\d+) `none` "
             r"\(generator2, `--outside --nulls 8`, (\d+) s\)",
             *((G2_OUTSIDE, k) for k in ("tables|outside|correct", "tables|outside|n", "tables|nulls|correct",
                                         "tables|nulls|n", "wall_s"))),
    recorded("bench_diagnose.py: single effects over operating points, lab (with nulls) and generator2: right, cases, wall [s]",
             r"\(`--points`\) (\d+)/(\d+) on the lab \((\d+) s; nulls (\d+)/(\d+) with `--nulls 8`\) and (\d+)/(\d+) on "
             r"generator2 \((\d+) s\)",
             *((LAB_POINTS, k) for k in ("tables|singles|correct", "tables|singles|n", "wall_s", "tables|nulls|correct",
                                         "tables|nulls|n")),
             *((G2_POINTS, k) for k in ("tables|singles|correct", "tables|singles|n", "wall_s"))),
    recorded("bench_tune.py's search: the best verified crossover [rad/s], verified designs, starts, wall [s]",
             r"the best of a (\d+)-start search \(`--search-only --starts 30 --seed 1`\) (\d+\.\d) rad/s \((\d+) of (\d+) starts "
             r"verified, (\d+) s\)",
             *(("bench_tune.py --search-only --starts 30 --seed 1", k) for k in ("starts", "best_rad_s", "verified", "starts",
                                                                               "wall_s"))),
    recorded("bench_tune.py --robust: wall against the nominal [x, s]; 200 draws below the goals, least PM, GM, largest Ms; "
             "the same with standard errors x 10",
             r"`--robust` on the stored paper-fig4 fit: (\d+\.\d+)x the nominal wall time \((\d+\.\d) s against (\d+\.\d) s; "
             r"target 3x\), python-control on (\d+) drawn parameter sets x 3 radii: (none|\d+) below the goals \(least PM "
             r"(\d+\.\d+)°, GM (\d+\.\d+) dB, largest Ms (\d+\.\d+) dB; standard errors x 10: (\d+\.\d+)x, (none|\d+) below, "
             r"(\d+\.\d+)°, (\d+\.\d+) dB, (\d+\.\d+) dB\)",
             *((TUNE_ROBUST, k) for k in ("the fit|x_nominal", "the fit|wall_s", "nominal_wall_s", "the fit|draws",
                                          "the fit|draws_below", "the fit|draws_least_pm_deg", "the fit|draws_least_gm_db",
                                          "the fit|draws_largest_ms_db")),
             *((TUNE_ROBUST, f"{WIDE}|{k}") for k in ("x_nominal", "draws_below", "draws_least_pm_deg",
                                                     "draws_least_gm_db", "draws_largest_ms_db")),
             words=lambda v: [*v[:4], _none(v[4]), *v[5:9], _none(v[9]), *v[10:]]),
    recorded("bench_tune.py --check: python-control's tuned crossovers [rad/s], PM range [deg], least GM, largest Ms; "
             "the paper's design's crossovers and PM range; one start's and three starts' tuning [s]",
             r"`--check`: python-control on the exact discrete loop, tuned (\d+\.\d) / (\d+\.\d) / (\d+\.\d) rad/s, PM "
             r"(\d+\.\d)-(\d+\.\d)°, GM >= (\d+\.\d+) dB, Ms <= (\d+\.\d+) dB, the paper's design (\d+\.\d) / (\d+\.\d) / "
             r"(\d+\.\d) rad/s, PM (\d+\.\d)-(\d+\.\d)°[^|]*\| [^|]*one start \(`--check`\): (\d+\.\d) s wall against three "
             r"starts' (\d+\.\d) s \|",
             *((TUNE_CHECK, f"{CHECK_TUNED}|{k}") for k in ("crossover_rad_s", "pm_deg", "gm_db", "ms_db")),
             *((TUNE_CHECK, f"{CHECK_PAPER}|{k}") for k in ("crossover_rad_s", "pm_deg")),
             (TUNE_CHECK, "tuned, 1 NLP start|tuning_wall_s"), (TUNE_CHECK, f"{CHECK_TUNED}|tuning_wall_s"),
             words=lambda v: [*v[0], min(v[1]), max(v[1]), min(v[2]), max(v[3]), *v[4], min(v[5]), max(v[5]), v[6], v[7]]),
    recorded("bench_report.py: the 24-dataset batch with two workers [s], speed-up, reports, failures, exit code, peak per "
             "worker [MB]; the runs-per-dataset line [s, ms], 10/20/40 runs [s], its deviation [%]; one worker [s]",
             r"\| `--jobs 2`: (\d+) s, (\d+\.\d+)x; (\d+) reports, the (\d+) failures named, exit code (\d+); peak (\d+) / (\d+) "
             r"MB per worker; per dataset \(`--scaling-only`\) (\d+\.\d+) s \+ (\d+) ms per run \(10/20/40 runs: (\d+\.\d) / "
             r"(\d+\.\d) / (\d+\.\d) s, linear within (\d+\.\d) %\) \| `--jobs 1`: (\d+) s \|",
             *(("bench_report.py", k) for k in ("wall_jobs2_s", "speedup", "reports", "failures", "exit_code",
                                                "peak_mb_per_worker")),
             *(("bench_report.py --scaling-only", f"scaling|{k}") for k in ("line|whole report|intercept_s",
                                                                           "line|whole report|per_run_s", "per_dataset_s",
                                                                           "line|whole report|deviation_pct")),
             ("bench_report.py", "wall_jobs1_s"),
             words=lambda v: [*v[:5], *v[5], v[6], 1e3 * v[7], *v[8], *v[9:]]),
    recorded("bench_suite.py: the load; this tree's whole suite: passed, wall and CPU [min], its wall over the baseline's; "
             "the same tests: passed, wall, CPU [min]; the baseline's whole suite and the same tests: passed, wall, CPU [min]",
             r"\(load (\d+\.\d+) on 2 cores at the end\) \| the whole suite: (\d+) passed in (\d+\.\d) min \(`pytest -n auto`; "
             r"CPU (\d+\.\d) min\), (\d\.\d\d) of the baseline's wall; the tests both have \(and each one's README test\): "
             r"(\d+) passed in (\d+\.\d) min \(CPU (\d+\.\d) min\) \| 0725c05 \(`pytest`, one process\): the whole suite "
             r"(\d+) passed in (\d+\.\d) min \(CPU (\d+\.\d) min\); the same tests (\d+) passed in (\d+\.\d) min "
             r"\(CPU (\d+\.\d) min\) \|",
             (SUITE, "@load_1min"),
             *((SUITE, f"whole suite|head|{k}") for k in ("passed", "wall_s", "cpu_s")), (SUITE, "whole suite|baseline|wall_s"),
             *((SUITE, f"same tests|head|{k}") for k in ("passed", "wall_s", "cpu_s")),
             *((SUITE, f"{sel}|baseline|{k}") for sel in ("whole suite", "same tests") for k in ("passed", "wall_s", "cpu_s")),
             words=lambda v: [v[0], v[1], v[2] / 60, v[3] / 60, v[2] / v[4], v[5], v[6] / 60, v[7] / 60,
                              v[8], v[9] / 60, v[10] / 60, v[11], v[12] / 60, v[13] / 60]),
]

#: The README's benchmark figures that no record checks yet, and why.
UNRECORDED: list[tuple[str, str]] = []


def stale_recorded(readme: str | None = None, runs: dict | None = None) -> list[str]:
    """What README.md quotes from the benchmarks' recorded runs otherwise than they recorded, one line
    each, naming the run (its commit and time); ``[]`` when every one holds."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8") if readme is None else readme
    runs = load_records() if runs is None else runs
    out = []
    for (name, printed, today, holds), fig in zip(compare(readme, {"benchmarks": runs}, RECORDED), RECORDED):
        if not holds:
            when = "; ".join(f"{c}: commit {runs[c]['commit']}, {runs[c]['utc']}" for c in fig.commands)
            out.append(f"{name}: README {', '.join(printed)}, recorded {rounded(printed, today)} ({when})")
    return out


def _within(error_pct: float, bound: int) -> str:
    """``within N %`` as the README states a bound: the bound while ``error_pct`` holds it, else the error."""
    return f"within {bound} %" if abs(error_pct) <= bound else f"within {abs(error_pct):.1f} % (above {bound} %)"


def _at_least(value: float, bound: float) -> float:
    """A figure the README states as a bound (">= 80 %"): the bound itself while ``value`` holds it,
    else ``value`` (which then differs from the printed bound)."""
    return float(bound) if value >= bound else value


def _at_most(value: float, bound: float) -> float:
    """A figure the text states as a bound ("within 5°"): the bound itself while ``value`` holds it,
    else ``value`` (which then differs from the printed bound, unless it rounds to it)."""
    return float(bound) if value <= bound else value


def stale(source: str, values: dict, readme: str | None = None) -> list[str]:
    """What README.md quotes from ``source`` (a notebook or a test) otherwise than ``values``: one line
    per stale figure, naming it with the README's and today's numbers; ``[]`` when every one holds."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8") if readme is None else readme
    mine = [f for f in EMITTED if f.source == source]
    if not mine:
        raise ValueError(f"no README figure comes from {source!r}; sources: {sorted({f.source for f in EMITTED})}")
    return [f"{name}: README {', '.join(printed)}, today {rounded(printed, today)} ({source})"
            for name, printed, today, holds in compare(readme, {source: values}, mine) if not holds]


def notebook_values(nb) -> dict:
    """The values an executed notebook (an nbformat node) emitted under `NOTEBOOK_MIME`, merged."""
    values = {}
    for cell in nb.cells:
        for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
            values.update(out.get("data", {}).get(NOTEBOOK_MIME, {}))
    return values


def prose(nb) -> str:
    """The text of a notebook's markdown cells (an nbformat node, or the notebook's JSON as a dict)."""
    cells = nb["cells"] if isinstance(nb, dict) else nb.cells
    return "\n\n".join("".join(c["source"]) if isinstance(c["source"], list) else c["source"]
                         for c in cells if c["cell_type"] == "markdown")


def stale_prose(source: str, values: dict, text: str) -> list[str]:
    """What the notebook ``source``'s own ``text`` (`prose`) quotes otherwise than ``values``: one line
    per stale figure; ``[]`` when every one holds."""
    mine = [f for f in PROSE if f.source == source]
    return [f"{name}: the notebook's text {', '.join(printed)}, today {rounded(printed, today)} ({source})"
            for name, printed, today, holds in compare(text, {source: values}, mine, document=source) if not holds]


def _decimals(text: str) -> int:
    return len(text.split(".", 1)[1]) if "." in text else 0


def last_digit(text: str) -> float:
    """The size of the last printed digit of ``text``: 0.01 for ``1.08``, 1e-7 for ``7.3e-6``."""
    mantissa, _, exponent = text.lower().partition("e")
    return 10.0 ** (int(exponent or 0) - _decimals(mantissa))


def quoted(readme: str, figure: Figure, document: str = "README.md") -> list[str]:
    """The numbers ``figure`` quotes in ``readme`` (the text of ``document``), as printed; a pattern
    must match exactly once."""
    hits = list(re.finditer(figure.pattern, readme))
    if len(hits) != 1:
        raise ValueError(f"{document}: the figure '{figure.name}' (pattern {figure.pattern!r}) is quoted "
                         f"{len(hits)} times; expected once")
    return list(hits[0].groups())


def compare(readme: str, outputs: dict, figures: list[Figure] = FIGURES,
            document: str = "README.md") -> list[tuple[str, list[str], list, bool]]:
    """``(name, printed, today, holds)`` for every figure (``outputs``: the text of each source;
    ``readme``: the text of ``document`` that quotes them)."""
    rows = []
    for fig in figures:
        printed = quoted(readme, fig, document)
        today = fig.today(outputs)
        if len(today) != len(printed):
            raise ValueError(f"figure '{fig.name}': {len(printed)} numbers quoted, {len(today)} computed")
        holds = all(p == v if isinstance(v, str) else
                    math.isfinite(v) and abs(float(p) - v) <= 0.6 * last_digit(p)
                    for p, v in zip(printed, today))
        rows.append((fig.name, printed, today, holds))
    return rows


def _as_printed(p: str, v: float) -> str:
    """``v`` with the digits of the printed ``p`` (``7.3e-6``: ``7.3e-06``)."""
    mantissa, e, _ = p.lower().partition("e")
    return f"{v:.{_decimals(mantissa)}e}" if e else f"{v:.{_decimals(p)}f}"


def rounded(printed: list[str], today: list) -> str:
    return ", ".join(v if isinstance(v, str) else _as_printed(p, v) for p, v in zip(printed, today))


def run_sources(folder: Path) -> dict:
    """Run the README's source lines in ``folder`` (a copy of design/ and datasets/); return their outputs."""
    for cmd, keep in SOURCES.values():
        proc = subprocess.run(["bash", "-c", cmd], cwd=folder, capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"readme_figures: '{cmd}' exited {proc.returncode}: {proc.stderr[-2000:]}")
        if ">" not in cmd:
            (folder / keep).write_text(proc.stdout, encoding="utf-8")
    return read_sources(folder)


def read_sources(folder: Path) -> dict:
    return {name: (folder / keep).read_text(encoding="utf-8") for name, (_, keep) in SOURCES.items()}


def _table(rows, head: str) -> int:
    rows = list(rows)
    width = max([len("figure"), *(len(r[0]) for r in rows)]) + 2
    bad = 0
    print(f"{'figure':<{width}}{'README':<30}  {head}")
    for name, printed, today, holds in rows:
        bad += not holds
        print(f"{name:<{width}}{', '.join(printed):<30}  {rounded(printed, today)}{'' if holds else '   STALE'}")
    return bad


def _run_notebooks(paths: list[str]) -> int:
    import nbformat  # only for --notebook: executing a notebook
    from nbclient import NotebookClient  # (idem)

    readme, bad = (ROOT / "README.md").read_text(encoding="utf-8"), 0
    for p in paths:
        path = (Path.cwd() / p).resolve()
        source = path.relative_to(ROOT).as_posix()
        mine = [f for f in EMITTED if f.source == source]
        if not mine:
            sys.exit(f"readme_figures: README.md quotes no figure from {source}")
        nb = nbformat.read(path, as_version=4)
        NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
        print(source)
        bad += _table(compare(readme, {source: notebook_values(nb)}, mine), "today")
    return bad


def main(argv: list[str]) -> int:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    if argv[:1] == ["--notebook"] and len(argv) > 1:
        return 1 if _run_notebooks(argv[1:]) else 0
    if argv == ["--records"]:
        runs = load_records()
        bad = _table(compare(readme, {"benchmarks": runs}, RECORDED), "recorded (the benchmark's last run, not today's)")
        for cmd in dict.fromkeys(c for f in RECORDED for c in f.commands):
            r = runs.get(cmd)
            print(f"  python benchmarks/{cmd}: " + ("never recorded" if r is None else
                  f"commit {r['commit']}{' + uncommitted changes' if r['uncommitted_changes'] else ''}, {r['utc']}, "
                  f"load {r['load_1min']} on {r['cpus']} CPUs"))
        return 1 if bad else 0
    if argv == ["--list"]:
        for f in FIGURES:
            print(f"{f.name:<100} the README's line: {SOURCES[f.source][0]}")
        for f in EMITTED:
            print(f"{f.name:<100} {f.source}")
        for f in PROSE:
            print(f"{f.name:<100} {f.source}, in its own text")
        for f in RECORDED:
            print(f"{f.name:<100} recorded: {', '.join('benchmarks/' + c for c in f.commands)}")
        for what, why in UNRECORDED:
            print(f"{what:<100} unchecked: {why}")
        return 0
    if argv[:1] == ["--from"] and len(argv) == 2:
        outputs = read_sources(Path(argv[1]))
    elif not argv:
        import shutil  # only for a run of its own

        tmp = Path(tempfile.mkdtemp(prefix="readme-figures-"))
        for sub in ("design", "datasets"):
            shutil.copytree(ROOT / sub, tmp / sub)
        outputs = run_sources(tmp)
        print(f"outputs kept in {tmp}")
    else:
        sys.exit(__doc__)
    return 1 if _table(compare(readme, outputs), "today") else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

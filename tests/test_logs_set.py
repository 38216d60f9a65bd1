"""A slice of the logs-only set (issue 24, "What it must show"; the whole set: benchmarks/bench_logs_set.py).

Each case is made by tests/logs_set.py and fitted by `tapeid.ident.identify` as ``tapeid identify``
fits logs without injection. The criteria are the issue's: every reported parameter's error within
3 of its reported standard errors, every parameter the output calls identifiable within 5 % (lags
15 %, delays 0.5 ms), and what cannot be identified called so: the spring at 5 m/s from a start-up
and a steady run at 0.5 m/s, with the experiment that would identify it named.
"""

from __future__ import annotations

import traceback
from types import SimpleNamespace

import pytest
from conftest import in_workers
from logs_set import BY_LABEL, Z_LIMIT, dataset, score, tolerance

from tapeid.atomic import dumps_json
from tapeid.ident import identify

pytestmark = pytest.mark.slow  # three datasets simulated and fitted: about a minute on a quiet machine


#: The case each test fits: the `fits` fixture fits those of the tests this run selects (``-k`` fits
#: only theirs), two at a time in two worker processes.
CASE_OF = {
    "test_lab_startup_and_slow_steady_run_do_not_identify_the_spring_at_5_m_s": "plain",
    "test_lab_step_run_identifies_the_spring_at_5_m_s": "L-steps-fig4",
    "test_generator2_step_run_identifies_its_spring_at_5_m_s": "G-steps-film",
    "test_generator2_film_at_two_speeds_reports_no_unbounded_error_as_identified": "G-film-2speeds",
    "test_lab_film_at_two_speeds_gives_one_verdict_for_the_spring_at_5_m_s": "L-film-2speeds",
    "test_generator2_plain_plant_at_two_speeds_keeps_no_unbounded_film": "G-plain-2speeds",
    "test_generator2_step_run_with_three_lags_replays_the_final_fit_from_the_probe": "G-steps-lags",
    "test_generator2_1khz_step_run_keeps_the_measurement_delay_the_others_lean_on": "G1k-steps-md",
    "test_lab_steady_runs_at_two_speeds_do_not_call_a_wrong_sensor_lag_identifiable": "L-steady2-lags",
}


def fit(label: str) -> tuple:
    """The case's dataset made and identified: its `score` and what the tests read of the
    `Identification` (which does not pickle; this runs in a worker process): its verdicts, the fit's
    names, values and errors, the trials, the structure and its JSON document; ``(None, the
    traceback)`` when it raised (that case's test fails with it, the others go on)."""
    case = BY_LABEL[label]
    try:
        ident = identify(dataset(case))
    except Exception:
        return None, traceback.format_exc()
    read = SimpleNamespace(identifiability=tuple(ident.identifiability), selection=tuple(ident.selection),
                           fit=SimpleNamespace(names=tuple(ident.fit.names), values=tuple(ident.fit.values),
                                               se=tuple(ident.fit.se)),
                           structure=tuple(ident.structure), json=ident.to_json())
    return score(case, ident), read


@pytest.fixture(scope="module")
def fits(request) -> dict:
    """``{label: fit(label)}`` for the cases of the tests this run selects (`CASE_OF`)."""
    labels = sorted({CASE_OF[item.originalname] for item in request.session.items
                     if item.module is request.module and getattr(item, "originalname", "") in CASE_OF})
    return dict(zip(labels, in_workers(fit, labels)))


def _fitted(fits: dict, label: str) -> tuple:
    sc, ident = fits[label]
    if sc is None:
        pytest.fail(f"{label}: identify raised\n{ident}")
    return sc, ident


def _scored(fits: dict, label: str):
    sc, _ = _fitted(fits, label)
    for r in sc.rows:
        print(f"{label}: {r.name} truth {r.truth} value {r.value:.4g} +- {r.se:.2g} ({r.z:+.1f} se), "
              f"identifiable {r.identifiable} {r.note}")
    if sc.operating is not None:
        print(f"{label}: {sc.operating.name} identifiable {sc.operating.identifiable}: {sc.operating.note}")
    return sc


def _assert_criteria(sc) -> None:
    far = [f"{r.name} {r.z:+.1f} se" for r in sc.scored if not r.within_se]
    assert not far, f"errors beyond {Z_LIMIT:g} reported se: {far}"
    off = [f"{r.name} {r.value:.4g} vs {r.truth:.4g} (tolerance {tolerance(r.name, r.truth)[1]})"
           for r in sc.identifiable_rows if not r.within_tolerance]
    assert not off, f"called identifiable, outside the tolerance: {off}"


def test_lab_startup_and_slow_steady_run_do_not_identify_the_spring_at_5_m_s(fits):
    """The lab (input delay 2 ms, lags 6 and 3 ms), one start-up and a steady run at 0.5 m/s: K, D,
    the delay and both lags identified within tolerance and within 3 se, but D (1.948 +- 0.060: its
    3.1 % error is above the 2.5 % that puts a 5 % answer at two standard errors, so it is fitted but
    not called identifiable); the spring at 5 m/s called not identifiable, naming the step
    experiment that would identify it."""
    sc = _scored(fits, "plain")
    _assert_criteria(sc)
    assert {r.name for r in sc.rows} == {"K", "D", "tau", "sensor_lag.tau", "amplifier_lag.tau"}
    assert all(r.identifiable for r in sc.rows if r.name != "D")
    d = next(r for r in sc.rows if r.name == "D")
    assert d.identifiable is False and d.se > 0.025 * d.value
    assert sc.operating is not None and sc.operating.identifiable is False
    assert "tapeid excite --steps" in sc.operating.note


def test_lab_step_run_identifies_the_spring_at_5_m_s(fits):
    """The lab's Fig. 4 plant (air film K_eff 600 N/m at 5 m/s), one run of the default step schedule
    (half of the two runs `tapeid excite --steps` writes): the spring it observes at 5 m/s, K_eff,
    comes out within 5 % of 600 N/m and every parameter within 3 se; bounded to 3.0 % (604.9 +- 18.0),
    above the fit's 2.5 % aim, it is called not identifiable at 5 m/s, and the plain K (the same
    spring) with it: one verdict."""
    sc = _scored(fits, "L-steps-fig4")
    _assert_criteria(sc)
    spring = next(r for r in sc.rows if r.name in ("K", "air_entrainment.K_eff"))
    assert abs(spring.truth - 600.0) < 1.0 and abs(spring.value - 600.0) < 0.05 * 600.0  # the spring at 5 m/s
    if sc.operating is not None and not sc.operating.identifiable:
        assert spring.se > 0.025 * spring.value and not spring.identifiable  # one verdict for one quantity
    else:
        assert spring.identifiable and spring.se <= 0.025 * spring.value


def test_generator2_step_run_identifies_its_spring_at_5_m_s(fits):
    """generator2 (its own plant, loops and air-film law; K_eff 800 N/m at 5 m/s, sensor lag 4 ms),
    one run of the default step schedule: the spring at 5 m/s within 5 % of 800 N/m, the sensor lag
    found, every reported parameter within 3 se."""
    sc = _scored(fits, "G-steps-film")
    _assert_criteria(sc)
    rows = {r.name: r for r in sc.rows}
    spring = rows.get("K") or rows["air_entrainment.K_eff"]
    assert spring.identifiable and abs(spring.truth - 800.0) < 1.0
    assert rows["sensor_lag.tau"].identifiable


def _verdicts(fits: dict, label: str):
    sc, ident = _fitted(fits, label)
    return ident, sc


def test_generator2_film_at_two_speeds_reports_no_unbounded_error_as_identified(fits):
    """generator2's film (K_eff 800 N/m) from a start-up and steady runs at 0.5 and 5 m/s: an earlier
    fit kept the film with K_eff 3660 +- inf. Every reported error is finite and nonzero or its
    parameter called not identifiable; a film whose parameters the runs do not bound is not kept
    (its trial says why); the JSON is strict."""
    ident, sc = _verdicts(fits, "G-film-2speeds")
    verdict = {v.name: v for v in ident.identifiability}
    for n, s in zip(ident.fit.names, ident.fit.se):
        assert (0 < s < float("inf")) or not verdict[n].identifiable, f"{n}: se {s} called identifiable"
    # the 3 ms input delay and an amplifier lag correlate at -1.000 at 500 Hz: the probe put it all in
    # the lag, the delay (at 0) was held and the lag kept at 3.01 +- 0.036 ms (83 se from none);
    # a parameter the probe does not identify now reports at least its probe's error (about 2.8 ms)
    rows = {r.name: r for r in sc.rows}
    if "amplifier_lag.tau" in rows:
        assert not rows["amplifier_lag.tau"].identifiable and rows["amplifier_lag.tau"].se > 1e-3
    _assert_criteria(sc)
    film = [t for t in ident.selection if t.effect == "air_entrainment"]
    if "air_entrainment" in ident.structure:
        assert all(0 < s < float("inf") for n, s in zip(ident.fit.names, ident.fit.se) if n.startswith("air_"))
    else:
        assert film and film[-1].decision == "rejected"
    dumps_json(ident.json)  # the Identification's to_json(); refuses NaN and infinities


def test_lab_film_at_two_speeds_gives_one_verdict_for_the_spring_at_5_m_s(fits):
    """The lab's film (K_eff 600 N/m at 5 m/s) from a start-up and steady runs at 0.5 and 5 m/s: the
    spring is observed mostly away from 5 m/s, so "K_eff at 5 m/s" is not identifiable, and the
    film's K_eff parameter (the same quantity) is not called identifiable either (an earlier fit
    called 532.9 +- 48 identifiable, -11 %), its reason pointing to the operating-point verdict."""
    ident, sc = _verdicts(fits, "L-film-2speeds")
    verdict = {v.name: v for v in ident.identifiability}
    at_op = next(v for v in ident.identifiability if v.name.startswith("K_eff at"))
    spring = verdict.get("air_entrainment.K_eff") or verdict["K"]
    if not at_op.identifiable and spring.name != "K":
        assert not spring.identifiable and at_op.name in spring.reason
    _assert_criteria(sc)


def test_generator2_plain_plant_at_two_speeds_keeps_no_unbounded_film(fits):
    """generator2's plain plant (K 2000 N/m, no film) from a start-up and steady runs at 0.5 and 2
    m/s: an earlier fit kept a film of 136 +- 21 N/m. A film is kept only when its likelihood ratio
    passes and its spring's honest error is within the limit."""
    ident, _ = _verdicts(fits, "G-plain-2speeds")
    film = [t for t in ident.selection if t.effect == "air_entrainment"]
    assert "air_entrainment" not in ident.structure, [t.note for t in film]
    assert film and film[-1].decision == "rejected"


def test_generator2_step_run_with_three_lags_replays_the_final_fit_from_the_probe(fits):
    """generator2's step run with a 3 ms input delay and 5 and 3 ms lags: the probe (a measurement
    delay among its candidates, at 0) is right, and the final fit without the measurement delay
    counts the first tensions of the windows inside the run, which the probe left out: carried
    from the probe, a sensor lag's state there had wandered to -98 N, the final fit started at a
    cost of 5e9 and ended in another minimum (delay 4.37 ms and amplifier lag 1.12 ms, 8.5 and 33
    se off). Every reported parameter within 3 se, the delay and both lags within tolerance."""
    _, sc = _verdicts(fits, "G-steps-lags")
    far = [f"{r.name} {r.z:+.1f} se" for r in sc.scored if not r.within_se]
    assert not far, far
    rows = {r.name: r for r in sc.rows}
    for name in ("tau", "sensor_lag.tau", "amplifier_lag.tau"):
        assert abs(rows[name].value - rows[name].truth) <= tolerance(name, rows[name].truth)[0], rows[name]
    # D 1.864 +- 0.076 (-6.8 %): its 4.1 % error is above the 2.5 % that puts a 5 % answer at two
    # standard errors, so it is not called identifiable (at the probe's 10 % rule it was, and missed)
    assert rows["D"].se > 0.025 * rows["D"].value and rows["D"].identifiable is False
    _assert_criteria(sc)


def test_generator2_1khz_step_run_keeps_the_measurement_delay_the_others_lean_on(fits):
    """generator2 at 1 kHz, a step run with a 1 ms measurement delay and a 4 ms sensor lag: the probe
    finds the delay at 0.74 +- 0.67 ms, no different from none, and held at none it pulled K from
    1995 to 1900 (-8.7 se) and the sensor lag from 3.99 to 4.94 ms (+11 se) under a likelihood ratio
    below its threshold. A kept parameter moved beyond 2 of its probe errors leans on the held one:
    the delay is kept (not called identifiable, its error the probe's), and every reported
    parameter is within 3 se, the identifiable ones within tolerance."""
    ident, sc = _verdicts(fits, "G1k-steps-md")
    rows = {r.name: r for r in sc.rows}
    assert "measurement_delay.tau" in rows and rows["measurement_delay.tau"].identifiable is False
    assert rows["measurement_delay.tau"].se > 5e-4
    refused = [t for t in ident.selection if t.action == "drop" and t.decision == "rejected"]
    assert refused and "of its probe error" in refused[0].note
    _assert_criteria(sc)


def test_lab_steady_runs_at_two_speeds_do_not_call_a_wrong_sensor_lag_identifiable(fits):
    """The lab (input delay 2 ms, lags 6 and 3 ms) from steady runs at 0.5 and 2 m/s alone: the loop
    is excited by its own sensor noise only, and the encoder speed's quantisation (the angle's,
    differenced over a sample) weighted as white noise gave the sensor lag 12.07 +- 0.53 ms (+11.5
    se), called identifiable. With the speed compared as the tape position (`encoder_position`)
    every reported parameter is within 3 se, and the lags, which these runs do not tell apart, are
    not called identifiable."""
    ident, sc = _verdicts(fits, "L-steady2-lags")
    verdict = {v.name: v for v in ident.identifiability}
    assert verdict["sensor_lag.tau"].identifiable is False, verdict["sensor_lag.tau"]
    _assert_criteria(sc)

"""Golden tests of the engineering formatting (tapeid/units.py): ms, %, wrapped phase, honest digits."""

from __future__ import annotations

import math

import pytest

from tapeid.units import (
    display_unit,
    error_decimals,
    fixed,
    frequency,
    percent,
    phase,
    quantity,
    quantity_parts,
    signed,
    significant,
    wrap_phase,
)


@pytest.mark.parametrize(("value", "se", "unit", "text"), [
    # the issue's own numbers (paper-fig4's fit): the solver's 0.002017 ± 7.011e-06 s
    (0.00201696, 7.01089721e-06, "s", "2.017 ± 0.007 ms"),
    (590.566131, 0.510573406, "N/m", "590.6 ± 0.5 N/m"),
    (1.98421485, 2.14850139e-03, "N s/m", "1.9842 ± 0.0021 N s/m"),
    (5.98207852e-03, 1.26787221e-05, "s", "5.982 ± 0.013 ms"),
    (0.9925, 0.0012, "-", "99.25 ± 0.12 %"),
    # the PDG rule at its edges: 354 -> two digits, 355 -> one, 950 -> up to 1000 and two
    (1.23456, 0.0354, "N", "1.235 ± 0.035 N"),
    (1.23456, 0.0355, "N", "1.23 ± 0.04 N"),
    (1.23456, 0.0949, "N", "1.23 ± 0.09 N"),
    (1.23456, 0.0950, "N", "1.23 ± 0.10 N"),
    (1.23456, 0.09996, "N", "1.23 ± 0.10 N"),
    # errors of tens: the value to the tens, never a spurious decimal; a value below its error
    (12345.0, 230.0, "N/m", "12350 ± 230 N/m"),
    (-0.00001, 0.5, "N", "0.0 ± 0.5 N"),
    # a time of 0.1 s or more is not a delay: it stays in s (the air film's build-up, a record length)
    (2.5, 0.0123, "s", "2.500 ± 0.012 s"),
    (0.4213, 0.1312, "s", "0.42 ± 0.13 s"),  # tau_air, once shown as 420 ± 130 ms
    (0.1, 0.0123, "s", "0.100 ± 0.012 s"),
    (0.0983, 0.0123, "s", "98 ± 12 ms"),
    # lengths: a reel radius in mm, a thickness or an eccentricity below 1 mm in µm, a span of 1 m or more in m
    (0.013, 2.1e-5, "m", "13.000 ± 0.021 mm"),
    (0.0114, 1.234e-4, "m", "11.40 ± 0.12 mm"),
    (5.2e-6, 1.1e-6, "m", "5.2 ± 1.1 µm"),
    (1.5, 0.0123, "m", "1.500 ± 0.012 m"),
    # units with an m in them are not lengths
    (5.08, 0.0123, "m/s", "5.080 ± 0.012 m/s"),
])
def test_a_value_shows_the_digits_its_error_supports_in_engineering_units(value, se, unit, text):
    assert quantity(value, se, unit) == text


def test_a_value_without_a_usable_error_says_so_with_four_digits():
    assert quantity(0.9925, None, "-") == "99.25 % (no error)"
    assert quantity(0.0020169600419, math.nan, "s") == "2.017 ms (no error)"
    assert quantity(590.566131, math.inf, "N/m") == "590.6 N/m (no error)"
    assert quantity(590.566131, 0.0, "N/m") == "590.6 N/m (no error)"
    assert quantity(0.003, 1e-6, "s", at_bound=True) == "3.000 ms (at its bound)"
    assert quantity_parts(0.00201696, 7.011e-6, "s") == ("2.017", "± 0.007", "ms")
    # radii and the air film's build-up as the report's operating point and parameter table show them
    assert quantity(0.0114, None, "m") == "11.40 mm (no error)" and quantity(0.33, None, "m") == "330.0 mm (no error)"
    assert quantity(0.42, None, "s") == "0.4200 s (no error)" and quantity(10e-6, None, "m") == "10.00 µm (no error)"
    assert display_unit("m") == (1e3, "mm") and display_unit("s") == (1e3, "ms")
    assert display_unit("m", 0.0) == (1e6, "µm") and display_unit("s", -0.5) == (1.0, "s")


@pytest.mark.parametrize(("se", "decimals"), [(0.0354, 3), (0.0355, 2), (0.949, 1), (0.95, 1), (0.9996, 1),
                                              (1.0, 1), (3.5, 1), (35.0, 0), (355.0, -2), (7.011e-3, 3)])
def test_error_decimals_follow_the_pdg_rule(se, decimals):
    assert error_decimals(se) == decimals


def test_error_decimals_refuse_an_error_that_is_not_one():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="positive finite standard error"):
            error_decimals(bad)


def test_rounding_is_half_up_of_the_number_as_written_and_never_minus_zero():
    assert percent(0.9925) == "99.3 %"  # the shrink; its binary value is 99.2499...
    assert fixed(2.675, 2) == "2.68" and fixed(-0.0004, 3) == "0.000" and fixed(1234.5, -1) == "1230"
    assert percent(0.004) == "0.4 %" and percent(1.0) == "100.0 %" and percent(math.nan) == "—"


def test_phases_are_wrapped_to_plus_minus_180_degrees():
    assert phase(-183.3) == "176.7°"  # the 'accumulated -183.3'
    assert phase(176.7) == "176.7°" and phase(-90.0) == "-90.0°" and phase(540.0) == "180.0°"
    assert phase(-180.0) == "180.0°" and phase(-179.96) == "180.0°" and phase(-179.94) == "-179.9°"
    assert wrap_phase(-183.3) == pytest.approx(176.7) and wrap_phase(360.0) == 0.0 and wrap_phase(-540.0) == 180.0


def test_bare_numbers_keep_four_significant_digits_without_exponents_in_the_engineering_range():
    assert significant(22.06, 3) == "22.1" and significant(150.0, 3) == "150" and significant(1234.5, 3) == "1230"
    assert significant(0.000123456) == "0.0001235" and significant(1.234e-6) == "1.234e-06"
    assert significant(22.0) == "22.00" and significant(0.0) == "0" and significant(math.inf) == "—"
    assert frequency(22.06) == "22.1 Hz" and frequency(21.97) == "22.0 Hz" and frequency(0.48828125) == "0.488 Hz"
    assert signed(-0.04) == "+0.0" and signed(-0.06) == "-0.1" and signed(0.02, 2) == "+0.02"

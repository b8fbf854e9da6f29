"""The measured Blue Robotics T200 model: data, PCHIP tables, voltage blend, inverse, power."""

from __future__ import annotations

import csv
from importlib.resources import files

import numpy as np
import pytest

from allocbench.model.t200 import KGF_N, VOLTAGES, t200_curves

SHEETS = [float(v) for v in VOLTAGES]
DIPS = {10: 0.0445, 12: 0.1334, 14: 0.0297, 16: 0.0, 18: 0.1334, 20: 0.0}  # N, largest fall-back


@pytest.fixture(scope="module")
def curves():
    return t200_curves()


def csv_rows(volts: int) -> list[dict[str, float]]:
    text = (files("allocbench") / "data" / "t200" / f"T200-{volts}V.csv").read_text()
    return [{k: float(x) for k, x in row.items()} for row in csv.DictReader(text.splitlines())]


@pytest.mark.parametrize("v, f_min, f_max", [(10, -22.7, 28.7), (16, -39.9, 51.5), (20, -49.4, 65.9)])
def test_sheet_maxima_match_the_published_table(curves, v, f_min, f_max):
    lo, hi = curves.thrust_range(v)
    assert lo == pytest.approx(f_min, abs=0.1) and hi == pytest.approx(f_max, abs=0.1)
    forces = [r["force_kgf"] * KGF_N for r in csv_rows(v)]
    assert (lo, hi) == pytest.approx((min(forces), max(forces)), abs=1e-12)


def test_currents_at_full_forward_and_full_reverse(curves):
    """At 1900 us: 13.60 / 23.83 / 31.21 A; the larger 24.30 / 32.17 A at 16 / 20 V are drawn at 1100 us."""
    assert [curves.current(1900, v) for v in (10, 16, 20)] == pytest.approx([13.60, 23.83, 31.21], abs=0.005)
    reverse = [curves.current(1100, v) for v in (10, 16, 20)]
    assert reverse == pytest.approx([13.617, 24.298, 32.173], abs=0.001)
    assert curves.current_table[:, [0, 3, 5]].max(axis=0) == pytest.approx([13.63, 24.30, 32.173], abs=0.001)


def test_tables_hit_the_samples_and_pchip_never_overshoots(curves):
    samples = np.searchsorted(curves.pwm_grid, curves.pwm_data)
    for table, data, quantity in (
        (curves.thrust_table, curves.thrust_data, curves.thrust),
        (curves.current_table, curves.current_data, curves.current),
    ):
        np.testing.assert_allclose(table[samples], data, rtol=0, atol=1e-12)
        i = np.minimum((curves.pwm_grid - 1100).astype(int) // 4, len(curves.pwm_data) - 2)
        lo = np.minimum(data[i], data[i + 1])
        hi = np.maximum(data[i], data[i + 1])
        assert np.all(table >= lo - 1e-12) and np.all(table <= hi + 1e-12)
        fine = np.linspace(1100, 1900, 8001)[1:-1] + 0.05  # non-integer PWM: PCHIP itself
        j = ((fine - 1100) // 4).astype(int)
        for col, v in enumerate(SHEETS):
            y = quantity(fine, v)
            assert np.all(y >= np.minimum(data[j, col], data[j + 1, col]) - 1e-12)
            assert np.all(y <= np.maximum(data[j, col], data[j + 1, col]) + 1e-12)


def test_integer_pwm_reads_the_table_non_integer_pwm_interpolates(curves):
    assert curves.thrust(1234, 16) == curves.thrust_table[134, 3]
    assert curves.thrust([1234.0, 1600], 16).tolist() == curves.thrust_table[[134, 500], 3].tolist()
    assert curves.thrust(1234.5, 16) == pytest.approx(curves.thrust_pchip(1234.5)[3], abs=1e-12)
    assert curves.thrust_table[134, 3] < curves.thrust(1234.5, 16) < curves.thrust_table[135, 3]


@pytest.mark.parametrize(
    "v, band",
    [
        (10, (1460, 1540)),
        (12, (1464, 1536)),
        (14, (1468, 1532)),
        (16, (1472, 1528)),
        (18, (1472, 1528)),
        (20, (1476, 1528)),
        (15, (1472, 1528)),
        (19, (1476, 1528)),
    ],
)
def test_dead_band_as_measured(curves, v, band):
    assert curves.dead_band(v) == band
    lo, hi = band
    assert np.all(curves.thrust(np.arange(lo, hi + 1), v) == 0.0)
    assert curves.thrust(lo - 1, v) < 0.0 < curves.thrust(hi + 1, v)


@pytest.mark.parametrize("volts", VOLTAGES)
def test_monotone_rule_differs_from_the_data_by_the_largest_dip(curves, volts):
    col = curves.thrust_table[:, VOLTAGES.index(volts)]
    k0 = 400
    fwd = np.maximum.accumulate(col[k0:]) - col[k0:]
    rev = col[k0::-1] - np.minimum.accumulate(col[k0::-1])
    assert max(fwd.max(), rev.max()) == pytest.approx(DIPS[volts], abs=1e-4)
    table = curves.inverse_table(volts)
    assert np.all(np.diff(table.thrust) > 0)
    assert table.thrust[table.pwm == 1500].tolist() == [0.0]


def brute_nearest(curves, f, v):
    """Nearest 1 us PWM by exhaustive search, ties to the one nearer 1500."""
    col = curves.thrust(curves.pwm_grid, v)
    err = np.abs(col[None, :] - np.asarray(f)[:, None])
    best = err.min(axis=1, keepdims=True)
    dist = np.where(err == best, np.abs(curves.pwm_grid - 1500), np.inf)
    return curves.pwm_grid[dist.argmin(axis=1)], best[:, 0]


@pytest.mark.parametrize("v", SHEETS + [15.0, 17.3])
def test_inverse_round_trip(curves, v):
    f_min, f_max = curves.thrust_range(v)
    f = np.linspace(f_min, f_max, 2001)
    pwm = curves.pwm_for_thrust(f, v)
    produced = curves.produced_thrust(f, v)
    np.testing.assert_allclose(produced, curves.thrust(pwm, v), rtol=0, atol=1e-12)
    best_pwm, best_err = brute_nearest(curves, f, v)
    tol = DIPS[int(v)] if v in SHEETS else max(DIPS.values())
    assert np.all(np.abs(produced - f) <= best_err + tol + 1e-9)
    if DIPS.get(v, 1) == 0.0:  # monotone sheet: exactly the nearest 1 us PWM
        assert np.array_equal(pwm, best_pwm)
        col = curves.thrust(curves.pwm_grid, v)
        k = np.clip(np.searchsorted(col, f), 1, len(col) - 1)
        assert np.all(np.abs(produced - f) <= 0.5 * (col[k] - col[k - 1]) + 1e-12)


@pytest.mark.parametrize("v", SHEETS + [15.0])
def test_zero_and_tiny_thrust_give_1500_and_exactly_zero(curves, v):
    f = [0.0, 1e-6, -1e-6, 0.0]
    assert curves.pwm_for_thrust(f, v).tolist() == [1500.0] * 4
    assert curves.produced_thrust(f, v).tolist() == [0.0] * 4
    assert curves.pwm_for_thrust(0.0, v, resolution_us=7.0) == 1500.0


def test_ties_go_to_the_pwm_nearer_1500(curves):
    table = curves.inverse_table(16)
    k = int(np.searchsorted(table.pwm, 1500))
    fwd = 0.5 * (table.thrust[k + 100] + table.thrust[k + 101])
    rev = 0.5 * (table.thrust[k - 101] + table.thrust[k - 100])
    assert curves.pwm_for_thrust([fwd, rev], 16).tolist() == [table.pwm[k + 100], table.pwm[k - 100]]


def test_resolution_grid_is_centred_on_1500_and_clipped(curves):
    f = np.linspace(-60.0, 70.0, 501)
    pwm = curves.pwm_for_thrust(f, 16, resolution_us=3.0)
    assert pwm.min() == 1100.0 and pwm.max() == 1900.0
    inner = pwm[(pwm > 1100) & (pwm < 1900)]
    assert np.all((inner - 1500) % 3 == 0)
    half = curves.pwm_for_thrust(f, 16, resolution_us=0.5)
    assert np.all((half * 2) % 1 == 0) and np.any(half % 1 == 0.5)
    np.testing.assert_allclose(curves.produced_thrust(f, 16, 0.5), curves.thrust(half, 16), rtol=0, atol=1e-12)
    assert curves.pwm_for_thrust([-21.0, 25.0, 26.0], 16, resolution_us=1000.0).tolist() == [1100, 1500, 1900]
    with pytest.raises(ValueError) as err:
        curves.pwm_for_thrust(1.0, 16, resolution_us=0.0)
    assert str(err.value) == "T200 PWM resolution must be a positive number of us, got 0.0"


def test_voltage_blend_is_linear(curves):
    pwm = np.r_[curves.pwm_grid, 1234.5, 1777.25]
    for quantity in (curves.thrust, curves.current):
        np.testing.assert_allclose(quantity(pwm, 15), 0.5 * (quantity(pwm, 14) + quantity(pwm, 16)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            quantity(pwm, 19.5), 0.25 * quantity(pwm, 18) + 0.75 * quantity(pwm, 20), rtol=0, atol=1e-12
        )
    assert curves.thrust(1900, 20) == curves.thrust_table[-1, 5]


@pytest.mark.parametrize("v", [9.5, 20.5, float("nan")])
def test_voltage_outside_the_data_raises(curves, v):
    expected = f"T200 supply voltage {v:g} V is outside the measured range [10, 20] V"
    for call in (
        lambda: curves.thrust(1600, v),
        lambda: curves.current(1600, v),
        lambda: curves.pwm_for_thrust(5.0, v),
        lambda: curves.produced_thrust(5.0, v),
        lambda: curves.thrust_range(v),
        lambda: curves.power_of_thrust(5.0, v),
        lambda: curves.convex_power_envelope(v),
    ):
        with pytest.raises(ValueError) as err:
            call()
        assert str(err.value) == expected


def test_pwm_outside_the_data_raises(curves):
    with pytest.raises(ValueError) as err:
        curves.thrust([1500, 1901], 16)
    assert str(err.value) == "T200 PWM must be within [1100, 1900] us"


@pytest.mark.parametrize("v", SHEETS + [15.0])
def test_convex_power_envelope_is_convex_and_below_the_data(curves, v):
    env = curves.convex_power_envelope(v)
    slopes = np.diff(env.power) / np.diff(env.thrust)
    assert np.all(np.diff(env.thrust) > 0) and np.all(np.diff(slopes) >= -1e-9)
    assert env(0.0) == 0.0 and (env.thrust[0], env.thrust[-1]) == curves.thrust_range(v)
    f = curves.thrust(curves.pwm_grid, v)
    p = v * curves.current(curves.pwm_grid, v)
    gap = p - env(f)
    assert gap.min() >= -1e-9
    assert env.max_gap_w == pytest.approx(gap.max(), abs=1e-12)
    assert env.max_gap_pct == pytest.approx(100 * gap.max() / p.max(), abs=1e-12)
    if v in SHEETS:
        rows = csv_rows(int(v))
        f_rows = np.array([r["force_kgf"] * KGF_N for r in rows])
        p_rows = np.array([v * r["current_A"] for r in rows])
        assert np.all(env(f_rows) <= p_rows + 1e-9)


def test_envelope_gaps_per_sheet(curves):
    gaps = [round(curves.convex_power_envelope(v).max_gap_w, 1) for v in SHEETS]
    assert gaps == [3.2, 4.8, 3.4, 6.9, 17.7, 9.0]


def test_hover_energy_at_16_v_matches_the_csv_by_hand(curves):
    """10 N for 1 s at 16 V: rows 1636 us (0.99337 kgf, 1.6 A) and 1640 us (1.03419 kgf, 1.8 A)."""
    rows = {int(r["pwm_us"]): r for r in csv_rows(16)}
    f0, f1 = rows[1636]["force_kgf"] * KGF_N, rows[1640]["force_kgf"] * KGF_N
    assert f0 < 10.0 < f1
    i0, i1 = rows[1636]["current_A"], rows[1640]["current_A"]
    current = i0 + (10.0 - f0) / (f1 - f0) * (i1 - i0)
    energy_j = curves.power_of_thrust(10.0, 16) * 1.0
    assert energy_j == pytest.approx(16 * current, rel=0.01)
    assert 16 * current == pytest.approx(27.66, abs=0.01)
    assert curves.power_of_thrust([0.0, -10.0, 10.0], 16)[0] == 0.0


def test_curves_are_loaded_once_and_read_only(curves):
    assert t200_curves() is curves
    assert curves.thrust_table.shape == curves.current_table.shape == (801, 6)
    assert curves.voltages.tolist() == SHEETS
    with pytest.raises(ValueError):
        curves.thrust_table[0, 0] = 1.0

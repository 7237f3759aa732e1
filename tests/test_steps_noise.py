"""fit-steps on noisy bench data: the settled tail judged against the data's own noise.

The truth is spinectl's model (blocked-rotor steps simulated by
``identification.synthetic.voltage_steps`` with R = 2.5 ohm) or, for the rule itself, a
plain R-L circuit i(t) = V/R (1 - exp(-t/tau)) with known R; the noise is 1 % of the
current plus 10 mA (and 20 mV on the voltage), Gaussian, seeded. The last part checks
the streamed CSV reading the steps (and flux) files go through: values, line numbers
and messages across chunk boundaries, and memory.
"""

import tracemalloc

import numpy as np
import pandas as pd
import pytest

from identification import synthetic
from identification.data import StepsData, read_flux_csv, read_steps_csv
from identification.steps import TAIL_FRACTION, flux_points, tail_trend
from spinectl.errors import DataError
from spinectl.params import load_params

R_TRUE = load_params().electrical.coil_resistance_ohm
STEP_START_S, STEP_ON_S = 0.005, 0.15


@pytest.fixture(scope="module")
def clean_steps():
    """Noise-free simulated experiments at three angles (0 V, 12.5 V for 150 ms, 0 V)."""
    return synthetic.voltage_steps(angles_deg=[-3.0, 0.0, 3.0], voltage_noise_V=0.0,
                                   current_noise_A=0.0)


def noisy(df, seed, rel=0.01, add_A=0.01, volt_V=0.02):
    """The logged signals: current x (1 + rel e1) + add_A e2, voltage + volt_V e3."""
    rng = np.random.default_rng(seed)
    out = df.copy()
    i = out["current_A"].to_numpy()
    out["current_A"] = (i * (1 + rel * rng.standard_normal(i.size))
                        + add_A * rng.standard_normal(i.size))
    out["voltage_V"] = out["voltage_V"] + volt_V * rng.standard_normal(i.size)
    return out


def steps_only_on(df):
    """Each experiment cut before its switch-off: R can only come from the settled tail."""
    return df[df["t_s"] < STEP_START_S + STEP_ON_S - 1e-9].reset_index(drop=True)


def write_csv(path, df):
    df.to_csv(path, index=False, float_format="%.9g")
    return path


def old_rule_refuses(df):
    """The former test: the last 10 % of the current spans <= 2 % of its mean."""
    out = []
    for _, g in df.groupby("experiment", sort=False):
        i = g["current_A"].to_numpy()
        tail = i[-max(3, int(np.ceil(TAIL_FRACTION * i.size))):]
        out.append(np.ptp(tail) > 0.02 * np.mean(tail))
    return all(out)


@pytest.mark.parametrize("seed", range(5))
def test_settled_noisy_steps_give_the_resistance_within_2_percent(tmp_path, clean_steps, seed):
    on = noisy(steps_only_on(clean_steps), seed)
    assert old_rule_refuses(on)  # the noise matters: a range test refuses every experiment
    res = flux_points(write_csv(tmp_path / "steps.csv", on))
    assert list(res.experiments["method"]) == ["steady-state"] * 3
    assert res.resistance_method == "steady-state"
    assert res.resistance_ohm == pytest.approx(R_TRUE, rel=0.02)
    np.testing.assert_allclose(res.experiments["R_ohm"], R_TRUE, rtol=0.02)
    # the noise the tail test estimated is the noise put in (1 % of 5 A and 10 mA)
    sigma = np.hypot(0.01 * 12.5 / R_TRUE, 0.01)
    np.testing.assert_allclose(res.experiments["tail_noise_A"], sigma, rtol=0.3)


@pytest.mark.parametrize("seed", range(3))
def test_noisy_records_that_return_to_zero_give_the_resistance(clean_steps, seed):
    res = flux_points(steps_frame(noisy(clean_steps, seed)))
    assert list(res.experiments["method"]) == ["flux-return"] * 3
    assert res.resistance_ohm == pytest.approx(R_TRUE, rel=0.02)


@pytest.mark.parametrize("seed", range(3))
def test_a_small_step_where_10_mA_is_2_percent(clean_steps, seed):
    """1.25 V: the current settles at 0.5 A, so the additive noise is 2 % of it and the
    first sample is often above 2 % of the peak; the resistance still comes out."""
    low = steps_only_on(clean_steps)
    low = low.assign(current_A=low["current_A"] / 10, voltage_V=low["voltage_V"] / 10)
    res = flux_points(steps_frame(noisy(low, seed)))
    assert res.resistance_method == "steady-state"
    assert res.resistance_ohm == pytest.approx(R_TRUE, rel=0.02)


@pytest.mark.parametrize("seed", [None, 0, 1, 2])
def test_a_step_still_rising_is_refused_naming_the_experiment(tmp_path, clean_steps, seed):
    """Cut 8 ms after the step: the current is below 95 % of its final value, so the
    tail's mean would give R more than 5 % high."""
    cut = clean_steps[clean_steps["t_s"] < STEP_START_S + 0.008].reset_index(drop=True)
    i_end = cut.groupby("experiment")["current_A"].last().to_numpy()
    assert np.all(i_end < 0.95 * 12.5 / R_TRUE)  # really not settled
    df = cut if seed is None else noisy(cut, seed)
    f = write_csv(tmp_path / "rising.csv", df)
    with pytest.raises(DataError) as e:
        flux_points(f)
    msg = str(e.value)
    assert "\n" not in msg
    assert str(f) in msg and "experiment 'step01'" in msg and "not settled" in msg
    assert "rises" in msg and "`resistance=OHM`" in msg
    # with the resistance given, the same data are usable
    assert flux_points(f, resistance=R_TRUE).resistance_method == "given"


def test_an_unsettled_experiment_among_settled_ones_gives_no_resistance(clean_steps):
    on = noisy(steps_only_on(clean_steps), 7)
    short = on["experiment"].eq("step02") & (on["t_s"] >= STEP_START_S + 0.008)
    res = flux_points(steps_frame(on[~short].reset_index(drop=True)))
    ex = res.experiments.set_index("experiment")
    assert ex.loc["step02", "method"] == "none" and "rises" in ex.loc["step02", "note"]
    assert list(ex.loc[["step01", "step03"], "method"]) == ["steady-state"] * 2
    assert res.resistance_ohm == pytest.approx(R_TRUE, rel=0.02)
    assert "no R from it: the current still rises" in str(res)


@pytest.mark.parametrize("seed", range(4))
def test_the_rule_on_a_plain_rl_circuit(seed):
    """i = V/R (1 - exp(-t/tau)), R = 3 ohm, tau = 5 ms, logged at 2 kHz, records cut
    from 1 to 30 tau: a record the rule calls settled gives R within 2 %, and one cut
    within 2 tau (current below 87 % of V/R: R 15 % high or worse) is never settled."""
    r, tau, v = 3.0, 5e-3, 6.0
    rng = np.random.default_rng(seed)
    for n_tau in (1, 1.5, 2, 3, 4, 5, 7, 10, 15, 20, 30):
        t = np.arange(0.0, n_tau * tau, 5e-4)
        i = v / r * (1 - np.exp(-t / tau))
        i = i * (1 + 0.01 * rng.standard_normal(t.size)) + 0.01 * rng.standard_normal(t.size)
        u = np.full(t.size, v)
        tail = tail_trend(t, i, u)
        if tail.settled:
            assert tail.mean_V / tail.mean_A == pytest.approx(r, rel=0.02), n_tau
        if n_tau <= 2:
            assert not tail.settled, n_tau
        if n_tau >= 10:
            assert tail.settled, n_tau


# --------------------------------------------------------------------------- duplicates

def small_steps_csv(tmp_path, edit=None):
    df = synthetic.voltage_steps(angles_deg=[-2.0, 2.0], on_s=0.02, off_s=0.03,
                                 voltage_noise_V=0.0, current_noise_A=0.0)
    lines = df.to_csv(index=False).splitlines()
    if edit is not None:
        lines = edit(lines)
    f = tmp_path / "dup.csv"
    f.write_text("\n".join(lines) + "\n")
    return f, lines


def test_an_identical_row_twice_is_reported_with_both_rows(tmp_path):
    f, _ = small_steps_csv(tmp_path, lambda t: t[:31] + [t[30]] + t[31:])
    with pytest.raises(DataError) as e:
        read_steps_csv(f)
    msg = str(e.value)
    assert "\n" not in msg and str(f) in msg
    assert "row 32, column 't_s'" in msg and "duplicate of row 31" in msg
    assert "identical row" in msg and "experiment 'step01'" in msg


def test_the_same_time_stamp_with_other_values_is_reported(tmp_path):
    def edit(t):
        cells = t[40].split(",")
        cells[-1] = str(float(cells[-1]) + 0.5)  # another current at the same time
        return t[:41] + [",".join(cells)] + t[41:]
    f, _ = small_steps_csv(tmp_path, edit)
    with pytest.raises(DataError, match=r"row 42, column 't_s': experiment 'step01': the time "
                       r"stamp .* s of row 41 again, with other values"):
        read_steps_csv(f)


def test_an_experiment_logged_twice_is_reported(tmp_path):
    def edit(t):
        first = [r for r in t[1:] if r.startswith("step01,")]
        return t + first
    f, lines = small_steps_csv(tmp_path, edit)
    n = len(lines)
    with pytest.raises(DataError) as e:
        read_steps_csv(f)
    msg = str(e.value)
    k = n - sum(r.startswith("step01,") for r in lines) // 2 + 1  # line of the first copy
    assert f"row {k}" in msg and "duplicate of row 2" in msg and "identical row" in msg


def test_repeated_times_in_arrays_are_refused(clean_steps):
    df = clean_steps[clean_steps["experiment"] == "step01"].reset_index(drop=True)
    df = pd.concat([df.iloc[:50], df.iloc[49:]], ignore_index=True)
    with pytest.raises(DataError, match=r"sim: row 52, column 't_s': experiment 'step01': "
                       "times must increase strictly"):
        flux_points(steps_frame(df))


def test_the_noisy_file_reads_the_same_as_the_arrays(tmp_path, clean_steps):
    df = noisy(steps_only_on(clean_steps), 3)
    a = flux_points(write_csv(tmp_path / "s.csv", df))
    b = flux_points(steps_frame(df))
    assert a.resistance_ohm == pytest.approx(b.resistance_ohm, rel=1e-8)


def steps_frame(df, name="sim") -> StepsData:
    frame = pd.DataFrame({"experiment": df["experiment"], "t_s": df["t_s"],
                          "voltage_V": df["voltage_V"], "current_A": df["current_A"],
                          "theta_rad": np.deg2rad(df["theta_deg"]), "coil": "left",
                          "line": np.arange(len(df)) + 2})
    return StepsData(frame, name)


# --------------------------------------------------------------------------- reading
# The readers stream a CSV in chunks (spinectl.io._csv); these check that the rows,
# values and messages are those of the file, also across chunk boundaries.

def flux_text(n, seed=0):
    rng = np.random.default_rng(seed)
    th = rng.uniform(-0.08, 0.08, n)
    i = rng.uniform(0.1, 5.0, n)
    lam = 0.02 * i / (0.8 + i) * (1 + 0.01 * rng.standard_normal(n))
    return [f"{a!r},{b!r},{c!r}" for a, b, c in zip(th.tolist(), i.tolist(), lam.tolist(),
                                                    strict=True)]


def test_values_and_lines_across_chunks_with_comments_bom_and_crlf(tmp_path, monkeypatch):
    monkeypatch.setattr("spinectl.io._csv.CHUNK_ROWS", 37)
    rows = flux_text(500)
    lines = ["# synthetic", "", "theta_rad,current_A,flux_Wb"]
    line_of = []
    for k, r in enumerate(rows):
        if k in (100, 250):
            lines += ["# a note in the middle", "   "]
        lines.append(r)
        line_of.append(len(lines))
    f = tmp_path / "f.csv"
    f.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(lines).encode() + b"\r\n")
    d = read_flux_csv(f)
    np.testing.assert_array_equal(d.lines, line_of)
    want = np.array([[float(c) for c in r.split(",")] for r in rows])
    # every value is the file's decimal text read by Python's float(), exactly
    np.testing.assert_array_equal(np.c_[d.theta_rad, d.current_A, d.flux_Wb], want)
    # a bad cell in a later chunk names its own line
    k = 420
    lines[line_of[k] - 1] = rows[k].rsplit(",", 1)[0] + ",0.0l2"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=rf"f.csv: row {line_of[k]}, column 'flux_Wb': "
                       r"expected a number, got '0.0l2'"):
        read_flux_csv(f)


@pytest.mark.parametrize("edit,words", [
    (lambda t: t[:1] + [t[1] + ",7"] + t[2:], ["row 2", "more fields than the header"]),
    (lambda t: t[:50] + [t[50] + ",7"] + t[51:], ["not a readable CSV", "Expected 3 fields"]),
    (lambda t: t[:40] + [t[40].replace(",", ",,", 1)] + t[41:], ["Expected 3 fields"]),
], ids=["first row", "later row", "empty extra field"])
def test_a_row_with_more_fields_than_the_header_is_refused(tmp_path, edit, words):
    t = ["theta_rad,current_A,flux_Wb"] + flux_text(100)
    f = tmp_path / "x.csv"
    f.write_text("\n".join(edit([t[0]] + t[1:])) + "\n")
    with pytest.raises(DataError) as e:
        read_flux_csv(f)
    assert "\n" not in str(e.value) and str(f) in str(e.value)
    for w in words:
        assert w in str(e.value)


def test_a_byte_that_is_not_utf8_is_named_by_its_offset(tmp_path, monkeypatch):
    monkeypatch.setattr("spinectl.io._csv._BLOCK", 64)  # the byte in a later block
    head = "theta_rad,current_A,flux_Wb\n" + "\n".join(flux_text(20)) + "\n# caf"
    f = tmp_path / "latin.csv"
    f.write_bytes(head.encode() + b"\xe9\n")
    with pytest.raises(DataError, match=rf"not a text CSV file \(byte {len(head)} is not UTF-8"):
        read_flux_csv(f)


def test_other_columns_are_not_checked(tmp_path):
    t = ["theta_rad,note,current_A,flux_Wb,torque_Nm"]
    for r in flux_text(30):
        th, i, lam = r.split(",")
        t.append(f"{th},x y,{i},{lam},oops")
    f = tmp_path / "o.csv"
    f.write_text("\n".join(t) + "\n")
    d = read_flux_csv(f)
    assert d.n == 30 and np.all(d.current_A > 0.1)


def test_reading_holds_less_than_three_times_the_file(tmp_path):
    """tracemalloc (numpy and Python allocations) over reading a 60,000-row flux CSV: the
    peak stays below 3x the file (the former reader, all cells as Python strings, took
    about 10x; benchmarks/bench_fit.py measures the process's resident memory too)."""
    f = tmp_path / "big.csv"
    f.write_text("theta_rad,current_A,flux_Wb\n" + "\n".join(flux_text(60_000)) + "\n")
    size = f.stat().st_size
    tracemalloc.start()
    try:
        d = read_flux_csv(f)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert d.n == 60_000
    assert peak < 3 * size, (peak, size)

"""The Aurora Scientific ``.ddf`` reader (``muscle_jax.importers.ddf``), on workloopR's example
recordings read in place from ``../shared/data/external/workloopr/`` (never copied).

References, independent of the reader: workloopR's own test sums of the converted channels, the
raw lines of the files split by hand, the twitch of ``twitch_csv/`` that workloopR converted from
``twitch.ddf``, the protocol arrays (pulse times and the length of each recording) and a sine fit
of the work loop's length. Malformed input: the three files of ``bad/``, edited copies of a good
file, non-regular paths, and a hypothesis fuzz test over mutations of a good file.
"""

import contextlib
import io
import math
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from muscle_jax.errors import DataImportError
from muscle_jax.importers import ddf
from muscle_jax.importers.ddf import read_ddf

ROOT = Path(__file__).resolve().parents[1]
#: ``shared/data/external`` beside the project (``../shared``) or a folder above it.
EXTERNAL = next(
    (p / "shared" / "data" / "external" for p in ROOT.parents if (p / "shared").is_dir()),
    ROOT.parent / "shared" / "data" / "external",
)
WL = EXTERNAL / "workloopr"
FS = 10_000.0

pytestmark = pytest.mark.skipif(not WL.is_dir(), reason=f"the workloopR recordings are not at {WL}")


def _lines(name: str) -> list[str]:
    return (WL / name).read_text().split("\n")


def _write(tmp_path: Path, lines: list[str], name: str = "edited.ddf") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines))
    return path


def _replace_cell(lines: list[str], line: int, column: int, text: str) -> list[str]:
    """``lines`` with the tab-separated cell ``column`` (0 = the row's label) of 1-based ``line``
    replaced by ``text``."""
    cells = lines[line - 1].split("\t")
    cells[column] = text
    return [*lines[: line - 1], "\t".join(cells), *lines[line:]]


# ---- the good files against independent references ----------------------------------------------

#: workloopR's tests/testthat/test-read-ddf.R: sums of Position (AI0, mm), Force (AI1, mN) and
#: Stim over each file, as converted by its read_ddf (with the final all-zero row, which adds 0),
#: and the decimals they are given to.
WORKLOOPR_SUMS = {
    "workloop.ddf": ((1622.828, 3267965.800, 48.0), 3),
    "tetanus.ddf": ((4448.732, 2210595.621, 44.0), 3),
    "twitch.ddf": ((-24008.8626, 950311.5720, 2.0), 4),
}


@pytest.mark.parametrize("name", sorted(WORKLOOPR_SUMS))
def test_channel_sums_match_workloopr(name):
    rec = read_ddf(WL / name)
    (position, force, stim), decimals = WORKLOOPR_SUMS[name]
    half_digit = 0.5 * 10.0**-decimals + 1e-9
    assert abs(rec.channels["AI0"].sum() - position) <= half_digit
    assert abs(rec.channels["AI1"].sum() - force) <= half_digit
    assert rec.stim.sum() == stim
    assert rec.length_channel == "AI0" and rec.force_channel == "AI1"
    assert (rec.length_unit, rec.force_unit) == ("mm", "mN")


def test_values_by_hand_from_raw_lines():
    """Lines 26 and 1500 of workloop.ddf split by hand: mm = V x 1 mm/V, mN = V x 500 mN/V,
    TTL = V x 0.2; with gear ratio 2, length / 2 and force x 2."""
    lines = _lines("workloop.ddf")
    rec = read_ddf(WL / "workloop.ddf", gear_ratio=2.0)
    for line in (26, 1500):
        cells = [float(c) for c in lines[line - 1].split("\t")]
        i = int(cells[0])
        assert rec.sample[i] == i
        assert rec.channels["AI0"][i] == pytest.approx(cells[1] * 1.0, abs=1e-12)
        assert rec.channels["AI1"][i] == pytest.approx(cells[2] * 500.0, abs=1e-9)
        assert rec.channels["AI2"][i] == pytest.approx(cells[3] * 0.2, abs=1e-12)
        assert rec.length_mm[i] == pytest.approx(cells[1] / 2.0, abs=1e-12)
        assert rec.force_N[i] == pytest.approx(cells[2] * 500.0e-3 * 2.0, abs=1e-12)
        assert rec.stim[i] == cells[11]


def test_offset_is_subtracted_and_units_converted(tmp_path):
    """value = (volts - offset) x scale, then to mm and N: AI0 in cm with offset 0.25 V, AI1 in N
    with offset -0.1 V."""
    lines = _lines("workloop.ddf")
    lines = _replace_cell(lines, 8, 1, "cm")
    lines = _replace_cell(lines, 8, 2, "N")
    lines = _replace_cell(lines, 10, 1, "0.25")
    lines = _replace_cell(lines, 10, 2, "-0.1")
    rec = read_ddf(_write(tmp_path, lines))
    raw = [float(c) for c in lines[25].split("\t")]
    assert (rec.length_unit, rec.force_unit) == ("cm", "N")
    assert rec.length_mm[0] == pytest.approx((raw[1] - 0.25) * 1.0 * 10.0, abs=1e-12)
    assert rec.force_N[0] == pytest.approx((raw[2] + 0.1) * 500.0, abs=1e-9)


@pytest.mark.parametrize("name", ["workloop.ddf", "twitch.ddf", "tetanus.ddf"])
def test_header_and_time_from_sample_column(name):
    lines = _lines(name)
    rec = read_ddf(WL / name)
    assert rec.dmc_version == "5.3"
    assert rec.sample_frequency_Hz == FS
    assert rec.references["Area"] == (None, "sq. mm")
    assert rec.references["Force"] == (None, "mN")
    assert rec.references["Length"] == (None, "mm")
    assert [c.unit for c in rec.calibration.values()] == [
        "mm", "mN", "TTL", "", "", "", "", "", "mm", "mN"
    ]  # fmt: skip
    top = lines.index("\t".join(["Sample", *rec.calibration, "Stim"]))
    data = [line.split("\t") for line in lines[top + 1 :] if line.strip()]
    assert rec.final_zero_row_dropped
    assert all(float(c) == 0 for c in data[-1][1:])
    assert rec.sample.tolist() == [int(row[0]) for row in data[:-1]]
    np.testing.assert_array_equal(rec.time_s, rec.sample / FS)
    np.testing.assert_allclose(np.diff(rec.time_s), 1 / FS, rtol=1e-9)
    n = len(rec.time_s)
    assert all(len(a) == n for a in [rec.length_mm, rec.force_N, rec.stim, *rec.channels.values()])


@pytest.mark.parametrize("name", ["workloop.ddf", "twitch.ddf", "tetanus.ddf"])
def test_recording_lasts_as_the_protocol_says(name):
    """DMC runs the protocol as waits between commands; the stimulus commands run beside the
    next ones and ``Sine Wave`` holds the sequence for its cycles: the samples (without the final
    zero row) span the sum of the waits plus every sine's cycles / frequency."""
    rec = read_ddf(WL / name)
    duration = sum(c.wait_s for c in rec.protocol) + sum(
        c.settings["cycles"] / c.settings["frequency_Hz"]
        for c in rec.protocol
        if c.command == "Sine Wave"
    )
    assert len(rec.time_s) == round(duration * FS)


def _onset_samples(times_s) -> list[int]:
    """The samples DMC raises ``Stim`` at for pulses commanded at ``times_s``: one sample after
    the commanded time (seen in all three files)."""
    return [round(t * FS) + 1 for t in times_s]


def test_workloop_pulses_from_protocol():
    """Stimulus-Train .012, 300, 0.2, 4, 28: 4 pulses of 0.2 ms at 300 Hz, the first 12 ms after
    the command at 0 s, one train per cycle at 28 Hz for the 6 cycles of Sine Wave 28,3.15,6."""
    rec = read_ddf(WL / "workloop.ddf")
    train = rec.protocol[0]
    assert (train.wait_s, train.command, train.port) == (0.0, "Stimulus-Train", "Stimulator")
    assert train.settings == {
        "delay_s": 0.012,
        "pulse_frequency_Hz": 300.0,
        "pulse_width_ms": 0.2,
        "pulses": 4.0,
        "train_frequency_Hz": 28.0,
    }
    sine = rec.protocol[1]
    assert (sine.command, sine.port) == ("Sine Wave", "Length Out")
    assert sine.settings == {"frequency_Hz": 28.0, "amplitude": 3.15, "cycles": 6.0}
    expected = [0.012 + k / 28 + j / 300 for k in range(6) for j in range(4)]
    assert (rec.pulse_onsets_s * FS).round().astype(int).tolist() == _onset_samples(expected)
    np.testing.assert_allclose(rec.pulse_widths_s, round(0.2e-3 * FS) / FS, rtol=1e-12)


def test_tetanus_pulses_from_protocol():
    """Stimulus-Tetanus .1,275,.2,.081: pulses at 275 Hz from 0.1 s for 0.081 s, floor(275 x
    0.081) = 22 of them (as workloopR counts them), 0.2 ms each."""
    rec = read_ddf(WL / "tetanus.ddf")
    assert rec.protocol[0].settings == {
        "delay_s": 0.1,
        "pulse_frequency_Hz": 275.0,
        "pulse_width_ms": 0.2,
        "duration_s": 0.081,
    }
    expected = [0.1 + j / 275 for j in range(math.floor(275 * 0.081))]
    assert (rec.pulse_onsets_s * FS).round().astype(int).tolist() == _onset_samples(expected)
    np.testing.assert_allclose(rec.pulse_widths_s, 2 / FS, rtol=1e-12)


def test_twitch_pulse_from_protocol():
    rec = read_ddf(WL / "twitch.ddf")
    assert rec.protocol[0].settings == {"delay_s": 0.1, "pulse_width_ms": 0.2}
    assert (rec.pulse_onsets_s * FS).round().astype(int).tolist() == _onset_samples([0.1])
    np.testing.assert_allclose(rec.pulse_widths_s, [2 / FS], rtol=1e-12)


def test_twitch_csv_004_is_twitch_ddf():
    """Of the four twitches workloopR converted to CSV (``Time,Position,Force,Stim``, mN), only
    twitch004 is twitch.ddf; it matches it sample for sample. workloopR times sample ``i`` at
    ``(i + 1) / fs`` and keeps DMC's final zero row."""
    rec = read_ddf(WL / "twitch.ddf")
    matching = []
    for path in sorted((WL / "twitch_csv").glob("*.csv")):
        table = np.loadtxt(path, delimiter=",", skiprows=1)
        if np.allclose(table[:-1, 1], rec.channels["AI0"], atol=1e-9):
            matching.append(path.name)
            np.testing.assert_allclose(table[:-1, 2], rec.force_N * 1e3, atol=1e-9)
            np.testing.assert_array_equal(table[:-1, 3], rec.stim)
            np.testing.assert_allclose(table[:-1, 0], rec.time_s + 1 / FS, atol=1e-12)
            assert not table[-1, 1:].any()
    assert matching == ["twitch004.ddf.csv"]


def _sine_amplitude(t, x, frequency_Hz):
    """Least-squares amplitude of ``x ~ a + b sin(2 pi f t) + c cos(2 pi f t)``."""
    w = 2 * np.pi * frequency_Hz * t
    basis = np.stack([np.ones_like(t), np.sin(w), np.cos(w)], axis=1)
    coef = np.linalg.lstsq(basis, x, rcond=None)[0]
    return math.hypot(coef[1], coef[2])


def test_workloop_length_is_a_28_hz_sine_of_3_15_mm_at_the_lever():
    """``Sine Wave 28,3.15,6`` moves the lever 3.15 mm (zero to peak): the recorded lever
    position has that amplitude before the gear ratio (to 1 %, the lever following its command),
    and 3.15 / 2 mm after workloopR's gear ratio of 2; the command channel AO0 is the sine
    itself."""
    raw = read_ddf(WL / "workloop.ddf")
    geared = read_ddf(WL / "workloop.ddf", gear_ratio=2)
    t = raw.time_s
    on = (t >= 0.01 + 1 / 28) & (t <= 0.01 + 6 / 28)  # past the first cycle's start-up
    assert _sine_amplitude(t[on], raw.length_mm[on], 28.0) == pytest.approx(3.15, rel=0.01)
    assert _sine_amplitude(t[on], geared.length_mm[on], 28.0) == pytest.approx(1.575, rel=0.01)
    np.testing.assert_array_equal(geared.length_mm, raw.length_mm / 2)
    np.testing.assert_array_equal(geared.force_N, raw.force_N * 2)
    assert np.abs(raw.channels["AO0"]).max() == pytest.approx(3.15, abs=1e-9)


def test_gear_ratio_as_in_workloopr_vignette():
    """workloopR's introduction vignette applies ``fix_GR(wl_dat, GR = 2)`` to workloop.ddf and
    prints the maxima before and after: force 2796.289 -> 5592.578 mN, position 3.664524 ->
    1.832262 mm."""
    raw = read_ddf(WL / "workloop.ddf")
    geared = read_ddf(WL / "workloop.ddf", gear_ratio=2)
    assert raw.force_N.max() * 1e3 == pytest.approx(2796.289, abs=5e-4)
    assert geared.force_N.max() * 1e3 == pytest.approx(5592.578, abs=5e-4)
    assert raw.length_mm.max() == pytest.approx(3.664524, abs=5e-7)
    assert geared.length_mm.max() == pytest.approx(1.832262, abs=5e-7)
    assert geared.gear_ratio == 2.0


def test_channels_named_override_the_choice_by_unit(tmp_path):
    rec = read_ddf(WL / "workloop.ddf", length_channel="AO0", force_channel="AO1")
    np.testing.assert_array_equal(rec.length_mm, rec.channels["AO0"])
    np.testing.assert_array_equal(rec.force_N, rec.channels["AO1"] * 1e-3)
    where = str(WL / "workloop.ddf")
    with pytest.raises(DataImportError) as info:
        read_ddf(WL / "workloop.ddf", length_channel="AI1")
    assert str(info.value) == (
        f"{where}: length_channel AI1 is in 'mN', not a length unit (mm, cm, m, um, µm)"
    )
    with pytest.raises(DataImportError) as info:
        read_ddf(WL / "workloop.ddf", force_channel="AI9")
    assert str(info.value) == (
        f"{where}: force_channel 'AI9' is not a channel of the test data "
        "(AI0, AI1, AI2, AI3, AI4, AI5, AI6, AI7, AO0, AO1)"
    )
    two = _write(
        tmp_path, _replace_cell(_replace_cell(_lines("workloop.ddf"), 8, 4, "mm"), 9, 4, "1")
    )
    with pytest.raises(DataImportError) as info:
        read_ddf(two)
    assert str(info.value) == (
        f"{two}: channels AI0, AI3 are all in a length unit; name one with length_channel"
    )
    assert read_ddf(two, length_channel="AI3").length_channel == "AI3"
    none = _write(tmp_path, _replace_cell(_lines("workloop.ddf"), 8, 2, "TTL"), "no-force.ddf")
    with pytest.raises(DataImportError) as info:
        read_ddf(none)
    assert str(info.value) == (
        f"{none}: no recorded (AI) channel is in a force unit (mN, N, uN, µN); "
        "name one with force_channel"
    )


# ---- refusals ------------------------------------------------------------------------------------


def test_bad_units_refused():
    path = WL / "bad" / "bad_units.ddf"
    with pytest.raises(DataImportError) as info:
        read_ddf(path)
    assert str(info.value) == (
        f"{path}: line 8, column AI0: unit 'inch' is not one the calibration can mean "
        "(length mm, cm, m, um, µm; force mN, N, uN, µN; TTL, V or none)"
    )


def test_invalid_exp_refused():
    path = WL / "bad" / "invalid_exp.ddf"
    with pytest.raises(DataImportError) as info:
        read_ddf(path)
    assert str(info.value) == (
        f"{path}: line 17: protocol command 'Stimulus-Strange' is not one DMC writes "
        "(Stimulus-Train, Stimulus-Twitch, Stimulus-Tetanus, Sine Wave, Sum-Sine Wave, Step, "
        "Ramp, Trigger, Stop)"
    )


def test_non_numeric_refused():
    path = WL / "bad" / "non-numeric.ddf"
    with pytest.raises(DataImportError) as info:
        read_ddf(path)
    assert str(info.value) == f"{path}: line 26, column AI5 (volts): '\"a\"' is not a number"


def _message(path) -> str:
    with pytest.raises(DataImportError) as info:
        read_ddf(path)
    return str(info.value)


def test_non_regular_paths_refused_without_opening(tmp_path):
    fifo = tmp_path / "pipe.ddf"
    os.mkfifo(fifo)

    def hung(signum, frame):
        raise TimeoutError(f"read_ddf({fifo}) blocked")

    # A reader that opened the FIFO would block until a writer came: fail instead of hanging.
    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(5)
    try:
        expected = f"{fifo}: a FIFO (named pipe), not a file: a .ddf file must be a file"
        assert _message(fifo) == expected
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert _message(tmp_path) == f"{tmp_path}: a folder, not a file: a .ddf file must be a file"
    missing = tmp_path / "missing.ddf"
    assert _message(missing) == f"{missing}: cannot read .ddf file (No such file or directory)"


def test_empty_large_and_binary_files_refused(tmp_path, monkeypatch):
    empty = tmp_path / "empty.ddf"
    empty.write_bytes(b"")
    assert _message(empty) == f"{empty}: empty file"
    nul = tmp_path / "nul.ddf"
    nul.write_bytes((WL / "twitch.ddf").read_bytes()[:100] + b"\x00\x01")
    assert _message(nul) == f"{nul}: not a text file (it holds NUL bytes)"
    noise = tmp_path / "noise.ddf"
    noise.write_bytes(bytes(range(1, 40)))
    assert _message(noise) == (
        f"{noise}: line 1: not a DMC data file (expected 'DMCv<version> Data File', got "
        "'\\x01\\x02\\x03\\x04\\x05\\x06\\x07\\x08\\t')"
    )
    monkeypatch.setattr(ddf, "MAX_DDF_BYTES", 300_000)
    path = WL / "workloop.ddf"
    assert _message(path) == (
        f"{path}: file is 325744 bytes, larger than the 300000 bytes a .ddf file may have"
    )


@pytest.mark.parametrize("ratio", [0, -2.0, math.nan, math.inf, True, "2"])
def test_bad_gear_ratio_refused(ratio):
    with pytest.raises(DataImportError, match=r"gear_ratio must be a finite number > 0, got "):
        read_ddf(WL / "workloop.ddf", gear_ratio=ratio)


#: Edits of workloop.ddf (1-based line, cell, new text) and the message's part after the path.
EDITS = {
    "first line": (1, 0, "Some Other File", "line 1: not a DMC data file "
                   "(expected 'DMCv<version> Data File', got 'Some Other File')"),
    "frequency": (2, 0, "Sample Frequency (Hz): 0", "line 2: the sample frequency must be > 0 "
                  "Hz, got 0"),
    "reference": (4, 0, "Reference Force: lots mN", "line 4: Reference Force 'lots mN' is not a "
                  "number and a unit (NaN where not set)"),
    "scale text": (9, 3, "x", "line 9, column AI2 (Scale (units/V)): 'x' is not a number"),
    "scale 0": (9, 2, "0", "calibration, column AI1: the scale is 0 units/V, so the channel "
                "records nothing"),
    "offset inf": (10, 1, "inf", "line 10, column AI0 (Offset (volts)): 'inf' is not a finite "
                   "number"),
    "settings": (18, 3, "28,3.15", "line 18: Sine Wave takes 3 setting(s) (frequency_Hz, "
                 "amplitude, cycles), got 2"),
    "wait": (18, 0, "-1", "line 18: the wait must be >= 0 s, got -1"),
    "cell nan": (40, 2, "nan", "line 40, column AI1 (volts): 'nan' is not a finite number"),
    "cell huge": (40, 2, "1e999", "line 40, column AI1 (volts): '1e999' is not a finite number"),
    "overflow": (40, 2, "1e308", "line 40, column AI1: 1e+308 V is not a finite number of mN "
                 "after the calibration"),
    "stim": (40, 11, "0.5", "line 40, column Stim: 0.5 is not 0 or 1"),
    "sample": (40, 0, "13", "line 40: Sample 13 follows 13; samples count up by 1 (a line is "
               "missing or repeated)"),
}  # fmt: skip


@pytest.mark.parametrize("edit", sorted(EDITS))
def test_edited_file_refused(tmp_path, edit):
    line, cell, text, message = EDITS[edit]
    path = _write(tmp_path, _replace_cell(_lines("workloop.ddf"), line, cell, text))
    assert _message(path) == f"{path}: {message}"


def test_missing_parts_refused(tmp_path):
    lines = _lines("workloop.ddf")
    no_protocol = _write(tmp_path, [x for x in lines if x != "Protocol Array:"], "a.ddf")
    assert _message(no_protocol) == (
        f"{no_protocol}: no 'Protocol Array:' line after line 12 (it starts the protocol array)"
    )
    dropped = _write(tmp_path, lines[:99] + lines[100:], "b.ddf")
    assert _message(dropped) == (
        f"{dropped}: line 100: Sample 75 follows 73; samples count up by 1 (a line is missing "
        "or repeated)"
    )
    cut = _write(tmp_path, [*lines[:50], lines[50][:20]], "c.ddf")
    assert _message(cut) == f"{cut}: line 51: 3 cells for the 12 columns of the test data"
    header_only = _write(tmp_path, lines[:25], "d.ddf")
    assert _message(header_only) == (
        f"{header_only}: the test data hold 0 sample(s); at least 2 are needed"
    )


# ---- fuzz ----------------------------------------------------------------------------------------

#: A short good file: workloop.ddf's header and calibration, its first 40 samples and DMC's final
#: zero row (long enough for every part, short enough to read 100 variants in about a second).
_WORKLOOP = _lines("workloop.ddf") if WL.is_dir() else [""] * 70
SHORT = [*_WORKLOOP[:65], "40\t" + _WORKLOOP[-2].split("\t", 1)[1], ""]
CELLS = st.sampled_from(
    ["", "x", '"a"', "nan", "inf", "-inf", "1e308", "-1e308", "1e999", "0", "1", "-0", "2.5",
     "mm", "mN", "N", "beardseconds", "0,0", "\r", " "]
) | st.text(max_size=8)  # fmt: skip


@st.composite
def _mutations(draw) -> bytes:
    """One mutation of :data:`SHORT`: truncation, a line dropped, duplicated or swapped, a cell
    replaced (anywhere, in the samples, or a calibration unit), random bytes spliced in, a wholly
    random or empty file."""
    lines = list(SHORT)
    kinds = ["truncate", "drop", "dup", "swap", "cell", "data", "unit", "bytes", "random"]
    kind = draw(st.sampled_from(kinds))
    if kind == "random":
        return draw(st.binary(max_size=200))
    text = "\n".join(lines).encode()
    if kind == "truncate":
        return text[: draw(st.integers(0, len(text)))]
    if kind == "bytes":
        at = draw(st.integers(0, len(text)))
        return text[:at] + draw(st.binary(min_size=1, max_size=8)) + text[at:]
    if kind == "unit":
        i = 7  # line 8: the calibration's units
    elif kind == "data":
        i = draw(st.integers(25, len(lines) - 2))  # a sample
    else:
        i = draw(st.integers(0, len(lines) - 1))
    if kind == "drop":
        del lines[i]
    elif kind == "dup":
        lines.insert(i, lines[i])
    elif kind == "swap":
        j = draw(st.integers(0, len(lines) - 1))
        lines[i], lines[j] = lines[j], lines[i]
    else:
        cells = lines[i].split("\t")
        cells[draw(st.integers(0, len(cells) - 1))] = draw(CELLS)
        lines[i] = "\t".join(cells)
    return "\n".join(lines).encode("utf-8", "surrogatepass")


def test_short_file_reads(tmp_path):
    """The fuzz test's base file is itself good."""
    assert len(read_ddf(_write(tmp_path, SHORT)).time_s) == 40


@settings(
    max_examples=100,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=_mutations())
def test_mutated_file_reads_or_is_refused_in_one_line(tmp_path, data):
    path = tmp_path / "fuzz.ddf"
    path.write_bytes(data)
    try:
        rec = read_ddf(path, gear_ratio=2.0)
    except DataImportError as exc:
        message = str(exc)
        assert message.startswith(f"{path}: ")
        assert message.isprintable()  # one line: no line breaks or control characters
        return
    n = len(rec.time_s)
    arrays = [rec.time_s, rec.length_mm, rec.force_N, rec.stim, *rec.channels.values()]
    assert n >= 2 and all(len(a) == n for a in arrays)
    assert all(np.all(np.isfinite(a)) for a in arrays)
    assert len(rec.pulse_onsets_s) == len(rec.pulse_widths_s)
    assert np.all(np.isfinite(rec.pulse_onsets_s)) and np.all(rec.pulse_widths_s > 0)
    assert set(np.unique(rec.stim)) <= {0, 1}


@settings(
    max_examples=40,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(data=_mutations())
def test_mutated_file_imports_or_exits_2_in_one_line_writing_nothing(tmp_path, data):
    """``muscle-jax import`` of a mutated file: a dataset, or exit 2 with one line on stderr that
    names the file, no traceback, and no output folder."""
    from muscle_jax.cli import main

    path = tmp_path / "fuzz.ddf"
    path.write_bytes(data)
    out = tmp_path / "out"
    shutil.rmtree(out, ignore_errors=True)
    with (
        contextlib.redirect_stderr(io.StringIO()) as err,
        contextlib.redirect_stdout(io.StringIO()),
    ):
        code = main(["import", str(path), "--out", str(out)])
    lines = err.getvalue().strip().splitlines()
    if code == 0:
        assert (out / "manifest.json").is_file()
        return
    assert code == 2 and "Traceback" not in err.getvalue()
    assert len(lines) == 1 and lines[0].startswith(f"muscle-jax: error: {path}: "), lines
    assert not out.exists()


def test_the_fuzz_base_file_imports(tmp_path, capsys):
    """The CLI fuzz test's base file gives a dataset, so that a refusal is the mutation's."""
    from muscle_jax.cli import main

    out = tmp_path / "out"
    assert main(["import", str(_write(tmp_path, SHORT)), "--out", str(out)]) == 0
    assert (out / "manifest.json").is_file()

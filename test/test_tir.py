"""The .tir reader: every shipped file reads; format features; [UNITS] conversion; clear errors."""
from __future__ import annotations

import hashlib
import math
import re

import numpy as np
import pytest

from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import MFEVAL_DEFAULTS, TirError, TyreProperties, parse_tir, read_tir

from _paths import TYRES, data_files

CONFIG = TYRES
ALL_FILES = data_files(CONFIG, "*.tir", 8)  # 5 MFeval examples + 3 Chrono files (config/tyres/SOURCES.md)
BOOK = CONFIG / "PacejkaBook_Defaults.tir"

MINIMAL = """[MDI_HEADER]
FILE_TYPE = 'tir'
FILE_VERSION = 3.0
[UNITS]
LENGTH = 'meter'
FORCE = 'newton'
ANGLE = 'radians'
MASS = 'kg'
TIME = 'second'
[MODEL]
FITTYP = 61 $Magic Formula version
LONGVL = 16.7
[DIMENSION]
UNLOADED_RADIUS = 0.3135
[VERTICAL]
FNOMIN = 4000
"""


def test_all_project_files_present():
    assert {p.name for p in ALL_FILES} == {
        "FSAE_Defaults.tir", "MagicFormula52_Paramerters.tir", "MagicFormula61_Paramerters.tir",
        "MagicFormula62_Paramerters.tir", "PacejkaBook_Defaults.tir", "VW_microbus__json__mf_185_80R14.tir",
        "audi__json__audi_Pac02Tire.tir", "feda__tires__335_65R22_5_G275MSA_60psi.tir"}


@pytest.mark.parametrize("path", ALL_FILES, ids=lambda p: p.name)
def test_every_file_reads_and_evaluates(path):
    tp = read_tir(path)
    assert tp.path == str(path) and tp.name == path.name
    assert tp.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert tp.mf_version in ("5.2", "6.1", "6.2")
    for key in ("FNOMIN", "UNLOADED_RADIUS", "LONGVL", "NOMPRES", "LMUX", "PCX1", "QSX12"):
        assert math.isfinite(tp[key])
    r = MagicFormula(tp).evaluate(tp["FNOMIN"], np.linspace(-0.2, 0.2, 9), 0.05)
    assert np.all(np.isfinite(r.Fx)) and np.all(np.isfinite(r.Fy)) and np.all(np.isfinite(r.Mz))


def test_known_values_and_conventions():
    tp = read_tir(CONFIG / "MagicFormula61_Paramerters.tir")
    assert tp.fittyp == 61 and tp.mf_version == "6.1"
    assert tp["FNOMIN"] == 6752.0 and tp["UNLOADED_RADIUS"] == 0.393581 and tp["PCX1"] == 1.457908
    assert tp["MASS"] == 10.0  # [INERTIA] MASS, not the [UNITS] entry
    assert tp.units["MASS"] == "kg" and tp.strings["TYRESIDE"] == "RIGHT"
    assert tp.get("NOT_A_KEY", -1.0) == -1.0 and "QSX13" in tp and "NOT_A_KEY" not in tp
    with pytest.raises(TypeError):
        tp.params["FNOMIN"] = 1.0  # read-only


def test_format_variants_map_to_mf52():
    feda = read_tir(CONFIG / "feda__tires__335_65R22_5_G275MSA_60psi.tir")
    assert feda.fittyp == 5 and feda.mf_version == "5.2"
    audi = read_tir(CONFIG / "audi__json__audi_Pac02Tire.tir")  # PAC2002, no FITTYP
    assert audi.fittyp == 6 and audi.mf_version == "5.2" and audi.strings["PROPERTY_FILE_FORMAT"] == "PAC2002"
    mf05 = parse_tir(MINIMAL.replace("FITTYP = 61 $Magic Formula version", "PROPERTY_FILE_FORMAT = 'MF_05'"))
    assert mf05.mf_version == "5.2"
    assert read_tir(CONFIG / "MagicFormula52_Paramerters.tir").fittyp == 6
    assert parse_tir(MINIMAL.replace("FILE_VERSION = 3.0", "FILE_VERSION = 2")).params["FILE_VERSION"] == 2.0
    assert parse_tir(MINIMAL.replace("FITTYP = 61", "FITTYP = 21")).mf_version == "5.2"
    assert read_tir(CONFIG / "MagicFormula62_Paramerters.tir").mf_version == "6.2"


def test_defaults_are_mfeval_s():
    tp = parse_tir(MINIMAL)
    for key in ("LMUX", "LKY", "LFZO", "LSGKP"):
        assert tp[key] == 1.0
    assert tp["PKY1"] == MFEVAL_DEFAULTS["PKY1"] == -20.0
    assert tp["QSX13"] == 0.0 and tp["Q_FZ2"] == 1e-4
    assert tp["NOMPRES"] == tp["INFLPRES"] == 220000.0
    only_nominal = parse_tir(MINIMAL + "[OPERATING_CONDITIONS]\nNOMPRES = 250000\n")
    assert only_nominal["INFLPRES"] == 250000.0  # no INFLPRES: run at the nominal pressure
    assert tp.explicit == {"FILE_VERSION", "FITTYP", "LONGVL", "UNLOADED_RADIUS", "FNOMIN"}


def test_line_endings_comments_and_syntax():
    crlf = parse_tir(MINIMAL.replace("\n", "\r\n"))
    cr = parse_tir(MINIMAL.replace("\n", "\r"))
    lf = parse_tir(MINIMAL)
    assert crlf.params == cr.params == lf.params
    extra = MINIMAL + ("! a comment line\n$ another\n[SHAPE]\n{radial width}\n 1.0 0.0\n 0.9 1.0\n"
                       "[LATERAL_COEFFICIENTS]\n  PCY1 =   1.3D+00   $ Fortran exponent\nPDY1=0.9\n"
                       "TEXT_KEY = 'some text $ not a comment'\nEMPTY_KEY =\n")
    tp = parse_tir(extra)
    assert tp["PCY1"] == 1.3 and tp["PDY1"] == 0.9
    assert tp.strings["TEXT_KEY"] == "some text $ not a comment"
    assert "EMPTY_KEY" not in tp


def test_units_are_converted_to_si(tmp_path):
    """A copy of the book tyre written in mm, kN, deg, gram, minute and kPa reads back as the SI original."""
    si = read_tir(BOOK)
    length, force, angle, mass, time, pressure = 1e3, 1e-3, 180.0 / math.pi, 1e3, 1.0 / 60.0, 1e-3
    factor = {  # file value = SI value * factor, derived by hand for each dimension
        **dict.fromkeys(["UNLOADED_RADIUS", "WIDTH", "RIM_RADIUS", "RIM_WIDTH", "BOTTOM_OFFST",
                         "ROAD_INCREMENT", "ELLIPS_MAX_STEP"], length),
        **dict.fromkeys(["LONGVL", "VXLOW"], length / time),
        **dict.fromkeys(["FNOMIN", "FZMIN", "FZMAX"], force),
        **dict.fromkeys(["VERTICAL_STIFFNESS", "LONGITUDINAL_STIFFNESS", "LATERAL_STIFFNESS",
                         "BOTTOM_STIFF"], force / length),
        "VERTICAL_DAMPING": force * time / length,
        "YAW_STIFFNESS": force * length / angle,
        **dict.fromkeys(["INFLPRES", "NOMPRES", "PRESMIN", "PRESMAX"], pressure),
        **dict.fromkeys(["ALPMIN", "ALPMAX", "CAMMIN", "CAMMAX"], angle),
        **dict.fromkeys(["MASS", "BELT_MASS"], mass),
        **dict.fromkeys(["IXX", "IYY", "BELT_IXX", "BELT_IYY"], mass * length ** 2),
        "GRAVITY": length / time ** 2,
        **dict.fromkeys(["HMAX_LOCAL", "TIME_SWITCH_INTEG"], time),
        **dict.fromkeys(["FREQ_LONG", "FREQ_LAT", "FREQ_YAW", "FREQ_WINDUP"], 1.0 / time),
    }
    lines, in_units = [], False
    for line in BOOK.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            in_units = stripped == "[UNITS]"
            lines.append(line)
            if in_units:
                lines.append("LENGTH = 'mm'\nFORCE = 'kN'\nANGLE = 'deg'\nMASS = 'gram'\nTIME = 'minute'\n"
                             "PRESSURE = 'kpa'")
            continue
        key = line.split("=", 1)[0].strip()
        if in_units and "=" in line:
            continue
        if key in factor and "=" in line:
            line = f"{key} = {si[key] * factor[key]!r} $ converted"
        lines.append(line)
    path = tmp_path / "book_mm_kN_deg.tir"
    path.write_text("\n".join(lines))
    tp = read_tir(path)
    assert tp.units["LENGTH"] == "mm" and tp.units["PRESSURE"] == "kpa"
    assert set(tp.params) == set(si.params)
    for key in si.params:  # converted ones come back; every Magic Formula coefficient is untouched
        assert tp[key] == pytest.approx(si[key], rel=1e-12), key
    a = MagicFormula(si).evaluate(3000.0, 0.05, 0.04, 0.02)
    b = MagicFormula(tp).evaluate(3000.0, 0.05, 0.04, 0.02)
    for c in ("Fx", "Fy", "Mz", "Mx", "My", "Re", "2a"):
        assert b[c] == pytest.approx(a[c], rel=1e-11, abs=1e-12), c


def test_pressure_unit_defaults_to_force_per_area():
    tp = parse_tir(MINIMAL.replace("FORCE = 'newton'", "FORCE = 'kN'").replace("FNOMIN = 4000", "FNOMIN = 4")
                   + "[OPERATING_CONDITIONS]\nNOMPRES = 220\n")  # kN/m^2 = kPa
    assert tp["FNOMIN"] == 4000.0 and tp["NOMPRES"] == pytest.approx(220000.0)


@pytest.mark.parametrize("bad, message", [
    (MINIMAL.replace("FNOMIN = 4000\n", ""), "required parameter FNOMIN is missing"),
    (MINIMAL.replace("UNLOADED_RADIUS = 0.3135\n", ""), "UNLOADED_RADIUS is missing"),
    (MINIMAL.replace("LONGVL = 16.7\n", ""), "LONGVL is missing"),
    (MINIMAL.replace("FITTYP = 61 $Magic Formula version\n", ""), "does not imply a Magic Formula version"),
    (MINIMAL.replace("FITTYP = 61", "FITTYP = 7"), "FITTYP is not supported"),
    (MINIMAL.replace("FILE_VERSION = 3.0", "FILE_VERSION = 4"), "FILE_VERSION is not supported"),
    (MINIMAL.replace("FNOMIN = 4000", "FNOMIN = 4x00"), "FNOMIN: the value is not a number: '4x00'"),
    (MINIMAL.replace("FNOMIN = 4000", "FNOMIN = 'heavy'"), "FNOMIN must be a number"),
    (MINIMAL.replace("FNOMIN = 4000", "FNOMIN = -4000"), "FNOMIN must be positive"),
    (MINIMAL.replace("FNOMIN = 4000", "FNOMIN = nan"), "the value is not a number: 'nan'"),
    (MINIMAL.replace("[VERTICAL]", "[VERTICAL"), "malformed section header"),
    (MINIMAL.replace("FNOMIN = 4000", "FNOMIN 4000"), "expected 'KEY = value'"),
    (MINIMAL.replace("FNOMIN = 4000", "FNOMIN = 'unterminated"), "unterminated string"),
    (MINIMAL + "[X]\nFNOMIN = 5000\n", "FNOMIN is defined twice"),
    (MINIMAL.replace("LENGTH = 'meter'", "LENGTH = 'furlong'"), "unknown LENGTH unit; known:"),
    (MINIMAL + "[SLIP_ANGLE_RANGE]\nALPMIN = 1\nALPMAX = -1\n", "ALPMIN is above ALPMAX: 1 > -1"),
    (MINIMAL.replace("FNOMIN = 4000", "3FNOMIN = 4000"), "invalid parameter name"),
])
def test_malformed_files_raise_with_file_and_line(tmp_path, bad, message):
    path = tmp_path / "bad.tir"
    path.write_text(bad)
    with pytest.raises(TirError) as info:
        read_tir(path)
    text = str(info.value)
    assert text.startswith(str(path)), text
    assert message in text, text
    assert isinstance(info.value, ValueError)


def test_error_names_the_line(tmp_path):
    path = tmp_path / "bad.tir"
    path.write_text(MINIMAL.replace("FNOMIN = 4000", "FNOMIN = oops"))
    with pytest.raises(TirError) as info:
        read_tir(path)
    expected_line = MINIMAL.splitlines().index("FNOMIN = 4000") + 1
    assert info.value.line == expected_line
    assert re.match(rf".*bad\.tir:{expected_line}: ", str(info.value))


def test_unreadable_inputs(tmp_path):
    with pytest.raises(TirError, match="cannot read"):
        read_tir(tmp_path / "missing.tir")
    binary = tmp_path / "binary.tir"
    binary.write_bytes(b"\x00\x01\x02[MODEL]")
    with pytest.raises(TirError, match="binary data"):
        read_tir(binary)
    with pytest.raises(TirError):
        parse_tir("just some words\n")


def test_with_overrides():
    tp = read_tir(BOOK)
    low = tp.with_overrides(LMUX=0.8, LMUY=0.7)
    assert isinstance(low, TyreProperties)
    assert low["LMUX"] == 0.8 and low["LMUY"] == 0.7 and tp["LMUX"] == 1.0
    assert low.sha256 == tp.sha256 and dict(low.overrides) == {"LMUX": 0.8, "LMUY": 0.7}
    a = MagicFormula(tp).evaluate(4000.0, 0.3, 0.0)
    b = MagicFormula(low).evaluate(4000.0, 0.3, 0.0)
    assert float(b.mux) == pytest.approx(0.8 * float(a.mux), rel=1e-12)
    with pytest.raises(KeyError):
        tp.with_overrides(NOT_A_PARAMETER=1.0)
    with pytest.raises(ValueError):
        tp.with_overrides(LMUX=float("inf"))
    with pytest.raises(ValueError):
        tp.with_overrides(FNOMIN=-1.0)


def _line_of(text: str, needle: str) -> int:
    return text.split("\n").index(needle) + 1


@pytest.mark.parametrize("key, value", [("FNOMIN", "4e-300"), ("FNOMIN", "1e30"), ("UNLOADED_RADIUS", "1e200"),
                                        ("UNLOADED_RADIUS", "0.001"), ("LONGVL", "1e6"),
                                        ("VERTICAL_STIFFNESS", "1.797e308"), ("NOMPRES", "1e-300")])
def test_absurd_magnitudes_are_a_tir_error_naming_the_range(key, value):
    text = MINIMAL + f"[EXTRA]\n{key}_X = 1\n"
    if f"{key} = " in MINIMAL:
        needle = next(ln for ln in MINIMAL.split("\n") if ln.startswith(f"{key} = "))
        text = text.replace(needle, f"{key} = {value}")
    else:
        text += f"{key} = {value}\n"
    with pytest.raises(TirError) as info:
        parse_tir(text, path="big.tir")
    assert info.value.line == _line_of(text, f"{key} = {value}")
    assert f"big.tir:{info.value.line}: {key} (SI" in str(info.value)
    assert "outside the physically sane range" in str(info.value)


def test_sane_range_is_checked_in_si_after_units():
    # 4 kN is fine; 4 mN (a FORCE unit mix-up) is not
    assert parse_tir(MINIMAL.replace("FORCE = 'newton'", "FORCE = 'kN'").replace("FNOMIN = 4000", "FNOMIN = 4"))
    with pytest.raises(TirError, match=r"FNOMIN \(SI.*\[1, 1e\+07\] N: 0\.004 N"):
        parse_tir(MINIMAL.replace("FORCE = 'newton'", "FORCE = 'mN'").replace("FNOMIN = 4000", "FNOMIN = 4"))
    with pytest.raises(ValueError, match="sane range"):
        parse_tir(MINIMAL).with_overrides(UNLOADED_RADIUS=1e200)


def test_magicformula_refuses_overflowing_magnitudes_with_a_value_error():
    """A TyreProperties built by hand (bypassing the reader's checks) gets a ValueError, not an OverflowError."""
    tp = parse_tir(MINIMAL)
    params = {**tp.params, "UNLOADED_RADIUS": 1e200}
    hand_made = TyreProperties(path="hand.tir", sha256=tp.sha256, text=tp.text, params=params, strings=tp.strings,
                               units=tp.units, explicit=tp.explicit, fittyp=tp.fittyp)
    with pytest.raises(ValueError, match="hand.tir: parameter magnitudes overflow"):
        MagicFormula(hand_made)


def test_units_key_given_twice_is_an_error():
    text = MINIMAL.replace("LENGTH = 'meter'\n", "LENGTH = 'meter'\nLENGTH = 'mm'\n")
    with pytest.raises(TirError) as info:
        parse_tir(text, path="u.tir")
    assert info.value.line == _line_of(text, "LENGTH = 'mm'")
    assert f"(first on line {_line_of(text, 'LENGTH = ' + chr(39) + 'meter' + chr(39))})" in str(info.value)


@pytest.mark.parametrize("separator", ["\x0c", "\x0b", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029"])
def test_lines_end_only_at_cr_lf(separator):
    """FF, VT, FS/GS/RS, NEL, LS/PS are not line ends (str.splitlines() would say they are)."""
    text = MINIMAL.replace("[MODEL]", f"$ comment{separator}with a break\n[MODEL]{separator}")
    bad = text.replace("FNOMIN = 4000", "FNOMIN = oops")
    with pytest.raises(TirError) as info:
        parse_tir(bad)
    assert info.value.line == _line_of(bad, "FNOMIN = oops")
    assert parse_tir(text)["FNOMIN"] == 4000.0
    crlf = bad.replace("\n", "\r\n")
    cr = bad.replace("\n", "\r")
    for other in (crlf, cr):
        with pytest.raises(TirError) as info2:
            parse_tir(other)
        assert info2.value.line == info.value.line


@pytest.mark.parametrize("line, message", [
    ("LONGVL = " + "1" * 20_000 + "x", "is not a number"),
    ("LONGVL = 1." + "1" * 20_000 + "e" + "1" * 20_000 + "x", "is not a number"),
    ("LONGVL = " + "1" * 200_000 + "e", "is not a number"),
    ("[" + " " * 3_000 + "!", "malformed section header"),
    ("[" + " \t" * 100_000 + "!", "malformed section header"),
    ("[" + "A " * 100_000 + "junk] x", "malformed section header"),
    ("NOTE = " + "'" + "x" * ((256 << 10) + 10), "longer than the"),
])
def test_long_malformed_lines_are_refused_in_linear_time(line, message):
    """The old patterns took ~20 s on the 20 000 digits and ~40 s on the 3 000 blanks here (O(n^2),
    O(n^3)); a linear reader needs milliseconds. The bound is loose for a busy shared machine."""
    import time

    text = MINIMAL.replace("LONGVL = 16.7", line) if line.startswith("LONGVL") else MINIMAL + line + "\n"
    t0 = time.monotonic()
    with pytest.raises(TirError, match=message) as info:
        parse_tir(text)
    assert time.monotonic() - t0 < 2.0
    assert len(str(info.value)) < 300  # the message quotes only the start of the line


def test_numbers_are_ascii_and_well_formed():
    for good, value in (("1.", 1.0), (".5", 0.5), ("-2.5D3", -2500.0), ("+1e-2", 0.01), ("3.e1", 30.0)):
        assert parse_tir(MINIMAL + f"[LONGITUDINAL_COEFFICIENTS]\nPCX1 = {good}\n")["PCX1"] == value
    for bad in ("\u0661\u0666", "1e", "1.2.3", ".", "1e+", "--1", "1_0"):
        with pytest.raises(TirError, match="is not a number"):
            parse_tir(MINIMAL + f"[LONGITUDINAL_COEFFICIENTS]\nPCX1 = {bad}\n")


def test_oversized_file_is_refused(tmp_path):
    from tyre_node.physics import tir

    path = tmp_path / "huge.tir"
    with open(path, "wb") as stream:
        stream.write(MINIMAL.encode())
        stream.truncate(tir.MAX_FILE_BYTES + 10)  # sparse: NULs are never read past the cap
    with pytest.raises(TirError, match="larger than the 524288 byte limit"):
        read_tir(path)


SECRET = "S3cr3tC0ntent"  # noqa: S105 - planted content a refusal must never echo
SECRET_PLACES = [
    ("a line with no '='", lambda t: t + f"root:{SECRET}:19000:0:99999:7:::\n"),
    ("an unknown key's value", lambda t: t + f"[X]\nNOTE = {SECRET}x!\n"),
    ("a known key's value", lambda t: t.replace("FNOMIN = 4000", f"FNOMIN = {SECRET}")),
    ("a quoted value", lambda t: t.replace("FNOMIN = 4000", f"FNOMIN = '{SECRET}'")),
    ("an unterminated string", lambda t: t.replace("FNOMIN = 4000", f"FNOMIN = '{SECRET}")),
    ("text after a string", lambda t: t.replace("LENGTH = 'meter'", f"LENGTH = 'meter' {SECRET}")),
    ("a unit", lambda t: t.replace("LENGTH = 'meter'", f"LENGTH = '{SECRET}'")),
    ("a section header", lambda t: t + f"[{SECRET}\n"),
    ("a parameter name", lambda t: t + f"3{SECRET} = 1\n"),
    ("a key defined twice", lambda t: t + f"[X]\n{SECRET} = 1\n{SECRET} = 2\n"),
    ("a number", lambda t: t.replace("FNOMIN = 4000", "FNOMIN = 31337e999")),
    ("a format", lambda t: t.replace("FITTYP = 61 $Magic Formula version\n", f"PROPERTY_FILE_FORMAT = '{SECRET}'\n")),
    ("a long line", lambda t: t + f"NOTE = '{SECRET}" + "x" * (256 << 10) + "'\n"),
    ("a FITTYP", lambda t: t.replace("FITTYP = 61", "FITTYP = 31337")),
    ("a range", lambda t: t + "[SLIP_ANGLE_RANGE]\nALPMIN = 31337\nALPMAX = -1\n"),
    ("a scale", lambda t: t.replace("FNOMIN = 4000", "FNOMIN = 31337e3")),
]


@pytest.mark.parametrize("where, plant", SECRET_PLACES, ids=[w for w, _ in SECRET_PLACES])
def test_a_refusal_reason_never_echoes_the_file_content(where, plant):
    """Issue 14 defect 3: a node's refusal quoted the first line of /etc/shadow. `TirError.reason`
    (what the node's refusal says) names the file, the line and what is wrong, never what the file
    holds there; `str()` (for `tyre mf`, the file's own user) still shows it."""
    with pytest.raises(TirError) as info:
        parse_tir(plant(MINIMAL), path="/some/file.tir")
    reason = info.value.reason
    assert reason.startswith("/some/file.tir"), reason
    assert SECRET.upper() not in reason.upper() and "31337" not in reason.replace(".", ""), (where, reason)
    assert str(info.value).startswith(reason) and len(str(info.value)) > len(reason)  # the owner's view

"""`tyre fit` building blocks without bags: the fitted .tir writer (in-place values, byte-for-byte
other lines, round trip, atomic, no overwrite), `MagicFormula.evaluate_with` (bit-identical to a
rebuilt model), the FITTYP filter (`parameters_read`) and the presets."""
from pathlib import Path

import numpy as np
import pytest

from tyre_node.fit.params import resolve
from tyre_node.fit.tirwrite import TirWriteError, render, write_fitted
from tyre_node.physics.mf import MagicFormula
from tyre_node.physics.tir import parse_tir, read_tir

TYRES = Path(__file__).resolve().parents[1] / "config" / "tyres"
BOOK = TYRES / "PacejkaBook_Defaults.tir"
MF52 = TYRES / "MagicFormula52_Paramerters.tir"
MF61 = TYRES / "MagicFormula61_Paramerters.tir"


def _lines(data: bytes) -> list[bytes]:
    return data.replace(b"\r\n", b"\n").replace(b"\r", b"\n").split(b"\n")


def test_written_file_keeps_every_unfitted_line_and_round_trips(tmp_path):
    tyre = read_tir(BOOK)
    values = {"LMUX": 1.0498765432109876, "PDY1": 0.9123456789012345, "LKY": 0.87654321}
    out = tmp_path / "fitted.tir"
    header = ["fitted by test", "second line"]
    written = write_fitted(out, BOOK, values, tyre, header)
    data, base = out.read_bytes(), BOOK.read_bytes()
    new_lines, old_lines = _lines(data), _lines(base)
    assert new_lines[:2] == [b"$ fitted by test", b"$ second line"]
    body = new_lines[2:]
    assert len(body) == len(old_lines)
    changed = [i for i, (a, b) in enumerate(zip(old_lines, body, strict=True)) if a != b]
    assert len(changed) == 3
    for i in changed:  # the key, the '=' column and the comment survive; only the number differs
        key = old_lines[i].split(b"=")[0]
        assert body[i].startswith(key) and body[i].split(b"$")[1:] == old_lines[i].split(b"$")[1:]
    for name, value in values.items():
        assert written[name] == value  # exactly: shortest repr round-trips
    again = read_tir(out)
    assert again.fittyp == tyre.fittyp and dict(again.units) == dict(tyre.units)
    assert {k: v for k, v in again.params.items() if k not in values} == \
        {k: v for k, v in tyre.params.items() if k not in values}


def test_a_name_absent_from_the_base_goes_into_its_section(tmp_path):
    text = BOOK.read_bytes()
    lines = [ln for ln in _lines(text) if not ln.startswith(b"LVYKA")]
    base = tmp_path / "base.tir"
    base.write_bytes(b"\n".join(lines))
    tyre = read_tir(base)
    assert "LVYKA" not in tyre.explicit
    data = render(base.read_bytes(), {"LVYKA": 1.25}, tyre, ["h"])
    assert parse_tir(data)["LVYKA"] == 1.25
    out = _lines(data)
    at = next(i for i, ln in enumerate(out) if ln.startswith(b"LVYKA"))
    section = max(i for i, ln in enumerate(out[:at]) if ln.startswith(b"["))
    assert out[section].startswith(b"[SCALING_COEFFICIENTS]")


def test_never_overwrites_without_force_and_writes_atomically(tmp_path):
    tyre = read_tir(BOOK)
    out = tmp_path / "f.tir"
    out.write_text("keep me")
    with pytest.raises(TirWriteError, match="--force"):
        write_fitted(out, BOOK, {"LMUX": 1.1}, tyre, ["h"])
    assert out.read_text() == "keep me"
    write_fitted(out, BOOK, {"LMUX": 1.1}, tyre, ["h"], force=True)
    assert read_tir(out)["LMUX"] == 1.1
    assert [p.name for p in tmp_path.iterdir()] == ["f.tir"]  # no temporary left behind


def test_crlf_file_keeps_its_line_ends(tmp_path):
    base = tmp_path / "crlf.tir"
    base.write_bytes(BOOK.read_bytes().replace(b"\r\n", b"\n").replace(b"\n", b"\r\n"))
    tyre = read_tir(base)
    data = render(base.read_bytes(), {"LKX": 1.1}, tyre, ["h"])
    assert b"\n" not in data.replace(b"\r\n", b"")
    assert parse_tir(data)["LKX"] == 1.1


@pytest.mark.parametrize("path", [BOOK, MF52, MF61])
def test_evaluate_with_is_bit_identical_to_a_rebuilt_model(path):
    tyre = read_tir(path)
    rng = np.random.default_rng(3)
    n = 3000
    fz = rng.uniform(0.3, 1.8, n) * tyre["FNOMIN"]
    kappa, alpha, gamma = rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-0.05, 0.05, n)
    values = {"LMUX": 1.07, "LKY": 0.9, "LTR": 1.2, "PDY1": tyre["PDY1"] * 0.95, "RBX1": tyre["RBX1"] * 1.1}
    outputs = ("Fx", "Fy", "Mz")
    varied = MagicFormula(tyre).evaluate_with(values, outputs, fz, kappa, alpha, gamma, 0.0, tyre["LONGVL"])
    rebuilt = MagicFormula(tyre.with_overrides(**values)).evaluate(fz, kappa, alpha, gamma, 0.0, tyre["LONGVL"])
    for ch in outputs:
        np.testing.assert_array_equal(getattr(varied, ch), getattr(rebuilt, ch))
    with pytest.raises(ValueError, match="derived"):
        MagicFormula(tyre).evaluate_with({"FNOMIN": 1.0}, outputs, fz, kappa, alpha)


def test_only_the_names_the_fittyp_uses_are_fitted():
    mf52, mf61 = MagicFormula(read_tir(MF52)), MagicFormula(read_tir(MF61))
    chosen52, unused52 = resolve(["PHY3", "PKY6", "PDY1"], mf52)
    chosen61, unused61 = resolve(["PHY3", "PKY6", "PDY1"], mf61)
    assert [p.name for p in chosen52] == ["PHY3", "PDY1"] and unused52 == ["PKY6"]
    assert [p.name for p in chosen61] == ["PKY6", "PDY1"] and unused61 == ["PHY3"]
    scaling, _ = resolve("scaling", mf61)
    assert [p.stage for p in scaling] == sorted((p.stage for p in scaling),
                                                key=["pure Fx", "pure Fy", "combined", "Mz"].index)
    assert {"LMUX", "LMUY", "LKX", "LKY", "LTR", "LXAL", "LYKA"} <= {p.name for p in scaling}
    assert all(p.lower <= p.base <= p.upper for p in scaling)
    with pytest.raises(ValueError, match="unknown preset"):
        resolve("everything", mf61)
    with pytest.raises(ValueError, match="cannot fit"):
        resolve(["NOT_A_NAME"], mf61)

"""`tyre fit` on bad input: each case a clear message and a non-zero exit, and no .tir written
(bags without references, too few samples, NaN, a base file of another FITTYP, a name the file
does not use, an existing output, a fit that does not converge). Real small MCAP bags."""
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.cli.main import main
from tyre_node.cli.train import node_physics
from tyre_node.fit.data import FitDataError, fit_data
from tyre_node.fusion.dataset import load_bags
from tyre_node.fusion.simbags import write_sim_bag
from tyre_node.physics.tir import read_tir

pytestmark = pytest.mark.timeout(120)
TALKER = Path(__file__).resolve().parent / "data" / "bags" / "talker"


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("fitcli")
    small = write_sim_bag(root, "step_steer", 4.0, seed=1, road="dry", internal_rate=500.0)
    tiny = write_sim_bag(root, "step_steer", 0.3, seed=2, road="dry", internal_rate=500.0)
    return root, small, tiny


def _fit(capsys, *argv):
    code = main(["fit", *map(str, argv), "--quiet"])
    return code, capsys.readouterr().err


def test_bags_without_references(bags, capsys):
    root, _, _ = bags
    code, err = _fit(capsys, TALKER, "-o", root / "a.tir")
    assert code == 2 and "no state paired with a reference" in err
    assert not (root / "a.tir").exists()


def test_too_few_samples(bags, capsys):
    root, _, tiny = bags
    code, err = _fit(capsys, tiny, "-o", root / "b.tir")
    assert code == 2 and "the fit needs at least" in err


def test_nan_in_the_data_is_refused_with_where_it_is(bags):
    _, small, _ = bags
    model, rules, _, _ = node_physics(None)
    samples, _, _ = load_bags([small], model, rules)
    samples.reference[17, 1] = np.nan
    with pytest.raises(FitDataError, match=r"1 samples hold NaN or inf \(first in .*wheels/"):
        fit_data(samples)


def test_base_file_of_another_fittyp_and_names_it_does_not_use(bags, capsys):
    root, small, _ = bags
    code, err = _fit(capsys, small, "--fittyp", "6", "-o", root / "c.tir")
    assert code == 2 and "is FITTYP 61" in err
    code, err = _fit(capsys, small, "--params", "PHY3,LMUY", "-o", root / "c.tir")
    assert code == 2 and "PHY3 change nothing" in err
    code, err = _fit(capsys, small, "--params", "wet", "-o", root / "c.tir")
    assert code == 2 and "unknown preset" in err
    assert not (root / "c.tir").exists()


def test_existing_output_needs_force(bags, capsys):
    root, small, _ = bags
    out = root / "d.tir"
    out.write_text("mine")
    code, err = _fit(capsys, small, "--params", "LKY", "-o", out)
    assert code == 2 and "--force" in err and out.read_text() == "mine"


def test_a_fit_that_does_not_converge_writes_nothing_unless_forced(bags, capsys):
    root, small, _ = bags
    out = root / "e.tir"
    code, err = _fit(capsys, small, "--params", "LKY,LMUY", "--max-nfev", "1", "--passes", "1", "-o", out)
    assert code == 3 and "did not converge" in err and not out.exists()
    code, _ = _fit(capsys, small, "--params", "LKY,LMUY", "--max-nfev", "1", "--passes", "1", "--force",
                   "--no-report", "-o", out)
    assert code == 3 and "THE FIT DID NOT CONVERGE" in out.read_text()
    assert read_tir(out).fittyp == 61


def test_force_overwrites_and_fit_all_fits_what_the_data_do_not_pin_down(bags, capsys):
    """--force only overwrites (it once also fitted every value, so overwriting changed the fit);
    --fit-all keeps a value the step steer does not excite (LMUX: no braking) fitted, marked forced."""
    import json

    root, small, _ = bags
    out = root / "f.tir"
    out.write_text("mine")
    statuses = {}
    for extra in (("--force",), ("--force", "--fit-all")):
        code, _ = _fit(capsys, small, "--params", "LMUX,LKY", "--passes", "1", "--no-report", *extra, "-o", out)
        assert code == 0
        rows = {p["name"]: p for p in json.loads(out.with_suffix(".json").read_text())["parameters"]}
        statuses[extra] = rows["LMUX"]["status"]
    assert statuses[("--force",)] in ("not excited", "not identified")
    assert statuses[("--force", "--fit-all")].startswith("forced")


def test_names_the_bags_do_not_excite_keep_the_first_pass_report(bags, capsys):
    """A step steer does not pin down LMUX (no braking to the peak): pass 2 has nothing to refit, and the
    JSON must still carry pass 1's stage report (it once came out empty, and `converged` true by default)."""
    import json

    root, small, _ = bags
    out = root / "lon.tir"
    code, _ = _fit(capsys, small, "--params", "LMUX", "--passes", "2", "--no-report", "-o", out)
    summary = json.loads(out.with_suffix(".json").read_text())
    statuses = {p["name"]: p["status"] for p in summary["parameters"]}
    assert code == 0, statuses
    assert statuses["LMUX"] in ("not excited", "not identified")
    assert len(summary["stages"]) == 1 and summary["stages"][0]["channels"] == ["Fx"], summary["stages"]

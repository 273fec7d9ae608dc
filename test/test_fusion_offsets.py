"""Issue 16 item 1: a plant tyre with zero-slip offsets is corrected at zero slip.

The plant runs the node's own .tir with non-zero shift coefficients (PHX1, PVX1: Fx at kappa = 0;
PHY1, PVY1: ply steer and conicity, Fy at alpha = 0; QHZ1: residual aligning torque) on top of the
simulator's default scaling mismatch, relaxation and sensor noise. The node's Magic Formula has all
shifts zero, so at zero slip it gives Fx = Fy = Mz = 0 exactly, and so did the old mirror-averaged
fusion (its correction was odd in slip). Real MCAP bags, the real trainer, the served checkpoint.
The reference at zero slip is the plant tyre itself (its MF, validated against MFeval, without
noise and in the steady state), evaluated independently of the bags.
"""
import re

import numpy as np
import pytest

pytest.importorskip("sensor_msgs.msg")

from tyre_node.cli.train import node_physics
from tyre_node.fusion.inference import load_fusion
from tyre_node.fusion.simbags import SimBagSpec, write_sim_bags
from tyre_node.fusion.train import TrainConfig, TrainJob, run_training
from tyre_node.physics import wheel
from tyre_node.sim.plant import PlantConfig, TyrePlant, default_tir_path

pytestmark = pytest.mark.timeout(300)

# Shifts of a passenger-car size (the audi PAC2002 file in config/tyres has PVY1 = 0.037, PHY1 = 0.0027).
# Signs chosen so that the shifts add (PKY1 < 0: a positive SHy lowers Fy at alpha = 0, as SVy < 0 does).
SHIFTS = {"PHX1": 0.002, "PVX1": -0.012, "PHY1": 0.004, "PVY1": -0.04, "QHZ1": 0.006}
TRAINING = [SimBagSpec("random", 25.0, seed=1, road="dry"), SimBagSpec("random", 25.0, seed=2, road="snow"),
            SimBagSpec("slalom", seed=4, road="dry"),
            SimBagSpec("braking", seed=5, road="dry", params=(("brake_torque", 3500.0),))]
HELD_OUT = [SimBagSpec("random", 10.0, seed=101, road="wet")]
LOADS = np.array([2500.0, 3500.0, 4500.0, 5500.0])
# (mu, largest error as a share of the offset for Fx, Fy, Mz): on the dry road trained on, and on a wet
# road never seen. Wider there because road friction reaches the network only through friction-relative
# ratios (`features.py`), so a correction is a multiple of S = mu Fz: an offset the tyre has independent
# of mu (the K_x S_Hx share of Fx at kappa = 0) is scaled by the unseen mu (docs/FUSION.md).
ROADS = ((1.0, (0.35, 0.25, 0.40)), (0.7, (0.5, 0.5, 0.5)))


def shifted_tir(folder):
    """The node's default .tir with the SHIFTS written in (the file's other lines unchanged)."""
    text = default_tir_path().read_text()
    for name, value in SHIFTS.items():
        text, n = re.subn(rf"^({name}\s*=\s*)\S+", rf"\g<1>{value!r}", text, flags=re.M)
        assert n == 1, name
    path = folder / "PacejkaBook_shifted.tir"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("offsets")
    tir = shifted_tir(root)
    plant = PlantConfig(tir_path=str(tir))
    train = write_sim_bags(root / "train", TRAINING, plant=plant, internal_rate=500.0)
    held_out = write_sim_bags(root / "eval", HELD_OUT, plant=plant, internal_rate=500.0)
    model, rules, tyre, profile = node_physics(None)
    job = TrainJob(train, root / "out" / "offsets.safetensors", model, tyre, rules, held_out,
                   TrainConfig(seed=0, progress=False, threads=1), report=False, profile=profile)
    outcome = run_training(job)
    return outcome, load_fusion(outcome.checkpoint, model), model, tir


def zero_slip(model, tir, mu):
    """(node MF, node brush, plant reference) as (N, 3) Fx, Fy, Mz at kappa = alpha = gamma = 0."""
    plant = TyrePlant(PlantConfig(tir_path=str(tir), transient=False, noise_std=(0.0,) * 6), n_wheels=len(LOADS))
    n = len(LOADS)
    vx, zero = np.full(n, 20.0), np.zeros(n)
    ref = plant.evaluate(LOADS, zero, zero, zero, vx, vx / 0.3, np.full(n, mu), 0.0, advance=False).wrench
    pac, bru = [], []
    for fz in LOADS:
        inp = wheel.WheelInput(Fz=float(fz), kappa=0.0, alpha=0.0, gamma=0.0, Vx=20.0, P=float(plant.pressure),
                               phit=0.0, road_friction=mu, omega=None)
        out = wheel.step(model, wheel.WheelState(), inp, 0)
        pac.append(out.pacejka)
        bru.append(out.brush)
    return np.asarray(pac)[:, [0, 1, 5]], np.asarray(bru)[:, [0, 1, 5]], ref[:, [0, 1, 5]]


def test_the_plant_really_has_offsets_the_node_model_lacks(trained):
    _, _, model, tir = trained
    pac, _, ref = zero_slip(model, tir, 1.0)
    np.testing.assert_allclose(pac, 0.0, atol=1e-6)      # the node's tyre: no shifts
    assert np.all(np.abs(ref[:, 0]) > 20.0) and np.all(np.abs(ref[:, 1]) > 150.0) and np.all(np.abs(ref[:, 2]) > 2.0)


@pytest.mark.parametrize("mu, tolerance", ROADS)
def test_zero_slip_offsets_are_learned(trained, mu, tolerance):
    """At zero slip the fused force has the plant's offset, within `tolerance` of it per channel (the MF
    and the mirror-averaged fusion are 100 % off: both are exactly zero there)."""
    _, fusion, model, tir = trained
    pac, bru, ref = zero_slip(model, tir, mu)
    n = len(LOADS)
    op = {"Fz": LOADS, "kappa": np.zeros(n), "alpha": np.zeros(n), "gamma": np.zeros(n), "Vx": np.full(n, 20.0),
          "P": np.full(n, 2.2e5), "phit": np.zeros(n), "road_friction": np.full(n, mu)}
    fused = fusion.fuse_batch(op, pac, bru, np.zeros((n, 2)))
    share = np.abs(fused - ref) / np.abs(ref)
    assert np.all(share < np.array(tolerance)), (share, fused, ref)


def test_held_out_fused_beats_the_magic_formula(trained):
    """On the held-out wet bag, every channel: the offsets are learned without giving up the rest."""
    outcome, _, _, _ = trained
    m = outcome.metrics
    for ch in ("Fx", "Fy", "Mz"):
        assert m["fused"][ch]["rmse"] < m["pacejka"][ch]["rmse"], (ch, m["fused"][ch], m["pacejka"][ch])

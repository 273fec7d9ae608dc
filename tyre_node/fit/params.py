"""What `tyre fit` can fit: presets, the stage each name belongs to, bounds, and the FITTYP filter.

Stages run in the order tyre engineers fit (Pacejka, TVD 3rd ed., 4.3; MF-Tool's work flow): the
pure-slip forces first (Fx on Fx, Fy on Fy), then the combined-slip weighting functions on Fx and
Fy together, then the aligning moment Mz (whose equations use the forces already fitted), and last
the relaxation (which needs the transient replay). A name is fitted only if it has an effect in
the base file: `effective_names` changes it on a probe grid over the file's load, slip, camber and
pressure ranges and keeps it if its stage's channels move. So the equations decide, not a table:
an MF 5.2 file never gets PKY6, an MF 6.1 file never gets PHY3, and a scaling factor of a
coefficient that is zero in the file (LHX when PHX1 = PHX2 = 0) is reported as without effect.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

from tyre_node.physics.mf import DERIVED_INPUTS, MagicFormula


@dataclass(frozen=True)
class Stage:
    """One least-squares stage: its name, the residual channels and whether it needs the replay."""

    name: str
    channels: tuple[str, ...]
    replay: bool = False


STAGES: tuple[Stage, ...] = (
    Stage("pure Fx", ("Fx",)),
    Stage("pure Fy", ("Fy",)),
    Stage("combined", ("Fx", "Fy")),
    Stage("Mz", ("Mz",)),
    Stage("relaxation", ("Fx", "Fy"), replay=True),
)


def _names(text: str) -> tuple[str, ...]:
    return tuple(text.split())


# preset -> stage name -> candidate names (TNO spelling); the FITTYP filter removes the unused ones
PRESETS: dict[str, dict[str, tuple[str, ...]]] = {
    "scaling": {
        "pure Fx": _names("LMUX LKX LCX LEX LHX LVX"),
        "pure Fy": _names("LMUY LKY LCY LEY LHY LVY LKYC"),
        "combined": _names("LXAL LYKA LVYKA"),
        "Mz": _names("LTR LRES LS LKZC"),
    },
    "pure": {
        "pure Fx": _names("PCX1 PDX1 PDX2 PDX3 PEX1 PEX2 PEX3 PEX4 PKX1 PKX2 PKX3 PHX1 PHX2 PVX1 PVX2"),
        "pure Fy": _names("PCY1 PDY1 PDY2 PDY3 PEY1 PEY2 PEY3 PEY4 PEY5 PKY1 PKY2 PKY3 PKY4 PKY5 PKY6 PKY7 "
                          "PHY1 PHY2 PHY3 PVY1 PVY2 PVY3 PVY4"),
        "Mz": _names("QBZ1 QBZ2 QBZ3 QBZ4 QBZ5 QBZ9 QBZ10 QCZ1 QDZ1 QDZ2 QDZ3 QDZ4 QDZ6 QDZ7 QDZ8 QDZ9 QDZ10 "
                     "QDZ11 QEZ1 QEZ2 QEZ3 QEZ4 QEZ5 QHZ1 QHZ2 QHZ3 QHZ4"),
    },
    # The force shifts (Pacejka TVD 4.3.2, eqs. 4.E17-4.E18, 4.E27-4.E29 at zero camber): a tyre of another
    # form often has them (the PAC2002 plant of `tyre eval`: PHX1, PHY1, PVY1 != 0) where the node's has none,
    # and a scaling factor of a zero shift (LHX, LHY, LVY) has no effect; without them the refit's stiffness
    # factors, right at large slip, are wrong near zero slip, where a shift decides the force (docs/FUSION.md,
    # "The force shifts in the refit").
    "shifts": {
        "pure Fx": _names("PHX1 PVX1"),
        "pure Fy": _names("PHY1 PVY1"),
    },
    "combined": {
        "combined": _names("RBX1 RBX2 RBX3 RCX1 REX1 REX2 RHX1 RBY1 RBY2 RBY3 RBY4 RCY1 REY1 REY2 RHY1 RHY2 "
                           "RVY1 RVY2 RVY3 RVY4 RVY5 RVY6"),
    },
    "relaxation": {
        # MF 6.x: sigma = K / C (Besselink 2010 eq. 19), so the carcass stiffnesses; MF 5.2: the PTX/PTY
        # relaxation-length scalings
        "relaxation": _names("LONGITUDINAL_STIFFNESS LATERAL_STIFFNESS PCFX1 PCFY1 LSGKP LSGAL"),
    },
}
STAGE_OF: dict[str, str] = {name: stage for preset in PRESETS.values() for stage, names in preset.items()
                            for name in names}

# Physical bounds. Scaling factors: positive, within a factor 10 (shape and curvature factors
# narrower: C outside 0.5..2 x or E beyond +-5 x is no longer the same curve family).
_SCALING_BOUNDS = {"LCX": (0.5, 2.0), "LCY": (0.5, 2.0), "LEX": (-5.0, 5.0), "LEY": (-5.0, 5.0),
                   "LHX": (-10.0, 10.0), "LHY": (-10.0, 10.0), "LVX": (-10.0, 10.0), "LVY": (-10.0, 10.0)}
# Primary coefficients whose sign or range the equations need (Pacejka TVD 4.3.2: C > 0 near 1.3-1.7,
# mu > 0, E <= 1 for a curve that does not bend back, relaxation stiffnesses > 0).
_COEFFICIENT_BOUNDS = {"PCX1": (0.8, 2.5), "PCY1": (0.8, 2.5), "PDX1": (0.05, 5.0), "PDY1": (0.05, 5.0),
                       "PEX1": (-20.0, 1.0), "PEY1": (-20.0, 1.0), "RCX1": (0.1, 3.0), "RCY1": (0.1, 3.0),
                       "QCZ1": (0.3, 3.0), "LONGITUDINAL_STIFFNESS": (1.0e3, 1.0e8),
                       "LATERAL_STIFFNESS": (1.0e3, 1.0e8)}


@dataclass(frozen=True)
class FitParameter:
    """One fitted name: base value, bounds, the typical variation used to judge excitation."""

    name: str
    stage: str
    base: float
    lower: float
    upper: float
    typical: float    # a plausible change of the value: a change this big must move the channel


def bounds_of(name: str, base: float) -> tuple[float, float]:
    """Physical bounds of one name around its base value (the base is always inside)."""
    if name in _COEFFICIENT_BOUNDS:
        low, high = _COEFFICIENT_BOUNDS[name]
    elif name in _SCALING_BOUNDS:
        low, high = _SCALING_BOUNDS[name]
    elif name.startswith("L") and name in STAGE_OF:
        low, high = 0.1, 10.0
    else:  # a secondary coefficient: its sign may flip, its size is bounded by the base's
        width = 3.0 * abs(base) + 1.0
        low, high = base - width, base + width
    return min(low, base), max(high, base)


def typical_change(name: str, base: float) -> float:
    """10 % for a scaling factor or a non-zero coefficient, 0.1 for a zero one; 0.5 for a curvature
    coefficient (PE*, RE*, QE*: E runs over about -2..1 between tyres, Pacejka TVD 4.3.2); 50 % for a
    carcass stiffness (relaxation lengths differ by a factor 2 between tyres, loads and pressures,
    Pacejka TVD 7.2; a 10 % change moves Fy by only ~0.1 % of its RMS on driving data, the whole
    excitation floor, so 10 % judged an excited stiffness "not excited" by the choice of streams)."""
    if name[:2] in ("PE", "RE", "QE"):
        return max(0.5, 0.1 * abs(base))
    if name in ("LONGITUDINAL_STIFFNESS", "LATERAL_STIFFNESS"):
        return 0.5 * abs(base)
    return 0.1 * abs(base) if base != 0.0 else 0.1


def effective_names(mf: MagicFormula, outputs: Sequence[str], candidates: Iterable[str]) -> set[str]:
    """The candidates whose change (10 %, or 0.1 from zero) moves any of `outputs` somewhere on a probe
    grid: loads 0.5-1.5 FNOMIN, kappa and alpha to +-0.3 / +-0.2, camber +-0.05 rad, pressure +-10 %."""
    import numpy as np

    tp = mf.tp
    grid = np.meshgrid([0.5, 1.0, 1.5], [-0.3, -0.05, 0.0, 0.05, 0.3], [-0.2, -0.03, 0.0, 0.03, 0.2],
                       [-0.05, 0.0, 0.05], [0.9, 1.0, 1.1], indexing="ij")
    fz, kappa, alpha, gamma, pressure = (g.ravel() for g in grid)
    args = (fz * tp["FNOMIN"], kappa, alpha, gamma, 0.0, tp["LONGVL"], pressure * tp["NOMPRES"])
    names = [n for n in candidates if n in tp and n not in DERIVED_INPUTS]
    reference = mf.evaluate_with({}, tuple(outputs), *args)
    used = set()
    for name in names:
        base = float(tp[name])
        trial = mf.evaluate_with({name: base * 1.1 if base else 0.1}, tuple(outputs), *args)
        if any(not np.array_equal(a, b, equal_nan=True) for a, b in zip(reference, trial, strict=True)):
            used.add(name)
    return used


def resolve(selection: str | Sequence[str], mf: MagicFormula) -> tuple[list[FitParameter], list[str]]:
    """The names of a preset (or an explicit list) that have an effect in the base file, as
    FitParameters in stage order, and the requested names without effect (reported, not fitted).

    Raises ValueError for an unknown preset or name."""
    if isinstance(selection, str):
        names = _preset_names(selection)
    else:
        unknown = [n for n in selection if n.upper() not in STAGE_OF]
        if unknown:
            raise ValueError(f"cannot fit {', '.join(unknown)}: choose from the presets' names "
                             f"({', '.join(sorted(STAGE_OF))})")
        names = list(dict.fromkeys(n.upper() for n in selection))
    tp = mf.tp
    chosen: list[FitParameter] = []
    unused: list[str] = []
    for stage in STAGES:
        in_stage = [n for n in names if STAGE_OF[n] == stage.name]
        if not in_stage:
            continue
        outputs = ("Fx", "Fy", "sigmax", "sigmay") if stage.replay else stage.channels
        read = effective_names(mf, outputs, in_stage)
        for n in in_stage:
            if n not in read:
                unused.append(n)
                continue
            base = float(tp[n])
            low, high = bounds_of(n, base)
            chosen.append(FitParameter(n, stage.name, base, low, high, typical_change(n, base)))
    return chosen, unused


def _preset_names(preset: str) -> list[str]:
    presets = [p.strip() for p in preset.split("+")]
    names: list[str] = []
    for p in presets:
        if p not in PRESETS:
            raise ValueError(f"unknown preset {p!r}; choose from {', '.join(PRESETS)} (or join them with '+')")
        for stage_names in PRESETS[p].values():
            names += stage_names
    return list(dict.fromkeys(names))


def by_stage(params: Iterable[FitParameter]) -> dict[Stage, list[FitParameter]]:
    """Stage -> its parameters, in STAGES order (only stages that have some)."""
    params = list(params)
    return {s: [p for p in params if p.stage == s.name] for s in STAGES if any(p.stage == s.name for p in params)}

"""Which reference channels a training set measures (issue 16 item 7: references that lack a channel).

Many simulators and rigs measure only some of Fx, Fy, Fz, Mx, My and Mz. The learned fusion corrects
Fx, Fy and Mz (`features.OUTPUTS`); its Fz, Mx and My are always the Magic Formula's. An output
channel is *unmeasured* when
- the user names it (`tyre train --unmeasured Mz`),
- the reference holds no finite value for it (NaN in every sample), or
- the reference is exactly zero in every sample: no tyre has a force or moment that is identically
  zero over a run, so an all-zero channel is a simulator or rig that does not model it (e.g. an
  independent simulator without aligning moment). It is treated as unmeasured, and said so.
An unmeasured channel is left out of the loss and the metrics, marked in the checkpoint (its header
metadata `unmeasured`) and the report, and the fused force falls back to the Magic Formula for it.
A channel that is NaN in only some samples stays measured; those samples are masked out of its loss
and metrics (`measured_mask`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from tyre_node.contract import WRENCH_CHANNELS  # the order of `dataset.SampleSet.reference` too
from tyre_node.fusion.features import OUTPUTS


@dataclass(frozen=True)
class ChannelPlan:
    """The fused outputs the reference measures, and why the others are not."""
    unmeasured: tuple[str, ...]       # subset of OUTPUTS, in OUTPUTS order
    reasons: dict[str, str]           # channel -> why it is unmeasured

    def messages(self) -> list[str]:
        """One line per unmeasured channel, for the console and the report."""
        return [f"reference channel {ch} is unmeasured ({self.reasons[ch]}): it is left out of the loss and the "
                "metrics, and the fused force falls back to the Magic Formula for it" for ch in self.unmeasured]


def check_names(names: Iterable[str]) -> tuple[str, ...]:
    """Validate channel names given by the user; returns them in OUTPUTS order."""
    names = tuple(names)
    unknown = [n for n in names if n not in OUTPUTS]
    if unknown:
        fixed = [n for n in unknown if n in WRENCH_CHANNELS]
        hint = (f" ({', '.join(fixed)}: the fused Fz, Mx and My are always the Magic Formula's, so the reference's "
                "are never used)") if fixed else ""
        raise ValueError(f"unknown unmeasured channel(s) {', '.join(unknown)}: choose from {', '.join(OUTPUTS)}{hint}")
    return tuple(ch for ch in OUTPUTS if ch in names)


def plan_channels(reference: np.ndarray, declared: Sequence[str] = ()) -> ChannelPlan:
    """Decide the unmeasured channels from the training reference (N, 3: Fx, Fy, Mz) and the declared ones.

    Raises ValueError when no channel is left to learn."""
    ref = np.asarray(reference, float).reshape(-1, len(OUTPUTS))
    declared = check_names(declared)
    reasons: dict[str, str] = {}
    for i, ch in enumerate(OUTPUTS):
        finite = np.isfinite(ref[:, i])
        if ch in declared:
            reasons[ch] = "declared unmeasured"
        elif not finite.any():
            reasons[ch] = "no finite value: NaN in every sample"
        elif np.all(ref[finite, i] == 0.0):
            reasons[ch] = f"exactly zero in all {int(finite.sum())} samples: treated as not modelled by the reference"
    unmeasured = tuple(ch for ch in OUTPUTS if ch in reasons)
    if len(unmeasured) == len(OUTPUTS):
        raise ValueError("the reference measures none of " + ", ".join(OUTPUTS) + ": "
                         + "; ".join(f"{ch} {reasons[ch]}" for ch in unmeasured) + "; nothing to learn")
    return ChannelPlan(unmeasured, reasons)


def measured_mask(reference: np.ndarray, unmeasured: Sequence[str]) -> np.ndarray:
    """(N, 3) bool: the sample's reference value is finite and its channel is measured."""
    ref = np.asarray(reference, float).reshape(-1, len(OUTPUTS))
    return np.isfinite(ref) & np.array([ch not in unmeasured for ch in OUTPUTS])[None, :]


def blank_unmeasured(reference: np.ndarray, unmeasured: Sequence[str]) -> np.ndarray:
    """A copy of the reference (N, 3) with NaN in the unmeasured channels (what the metrics skip)."""
    ref = np.array(reference, float).reshape(-1, len(OUTPUTS))
    ref[~measured_mask(ref, unmeasured)] = np.nan
    return ref

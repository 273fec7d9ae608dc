"""The fusion network (torch): a friction-relative residual on the Magic Formula, with a physics guard.

Choice: residual on the Magic Formula, not a learned blend.
    F_fused = F_MF * (1 + g(x)) + S * d(x)          (Fx, Fy; S = max(mu_road Fz, 1 N), `features.py`)
    Mz_fused = Mz_MF * (1 + g_M(x)) + S * R0 * d_M(x)
    g = GAIN_LIMIT * tanh(raw gain / GAIN_LIMIT)    (a bounded gain on the MF, |g| < GAIN_LIMIT)
The network sees the operating point and *both* model outputs (the brush output carries the
transient slip state, the MF the steady-state shape), so it can learn any blend, but it is not
limited to one: a convex blend w*F_MF + (1-w)*F_brush cannot correct an error that both models
share (a stiffness or friction mismatch against the real tyre), a residual can. Anchoring on the
MF keeps the fused output at the MF when the correction is zero (an untrained or saturated network
degrades to the better steady-state model, not to garbage), and making the correction relative to
S lets it transfer to road-friction levels absent from training. The gain term carries a
friction or stiffness mismatch as a ratio of the MF force, which the MF's own combined-slip
weighting then carries into combined slip: measured, a network with the additive term alone
learned the braking mismatch from straight braking but not in braking with some steering.

The physics guard (exact, by construction, in this order):
1. Mirror equivariance. With the mirror group G = {identity, kappa mirror, lateral mirror, both}
   acting on the features by the signs in `features.FEATURE_SIGNS` and on (Fx, Fy, Mz) by
   `features.NET_OUTPUT_SIGNS` (T_s on the additive part, +1 on the gains), the network output is
   the group average
       (d, g)(x) = 1/4 * sum_{s in G} T_s mlp(M_s x),
   so d(M_s x) = T_s d(x) and g(M_s x) = g(x) for every s: the correction to Fx is odd in kappa and
   even in the lateral slips, the corrections to Fy and Mz are odd in (alpha, gamma, phit) and even
   in kappa, and the gains are even in all slips (the MF force they multiply carries the parity).
   Consequently fuse(M_s inputs, M_s models) = T_s fuse(inputs, models): the fused force is odd in
   slip exactly as far as the two physics models are (the MF's conicity/ply-steer shifts and the
   brush's 1 + kappa are theirs, not the network's).
2. Friction bound on the total fused force. The horizontal force is scaled radially so that
       |(Fx, Fy)| <= B_F * S      (a friction circle with B_F = `force_bound`)
   and the moment is clamped to |Mz| <= B_M * S * R0 (B_M = `moment_bound`). B_F and B_M are fixed
   when training starts: GUARD_MARGIN times the 99.9th percentile of |F_ref|/S and |Mz_ref|/(S R0)
   on the training data, and stored in the checkpoint. Both the radial factor and the clamp are
   even under the mirrors, so step 2 keeps step 1's symmetry.
3. Unmeasured channels (`channels.py`): a channel the training reference lacks has its correction
   and gain held at zero (the friction circle sees the MF's value) and its output is the MF's.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tyre_node.fusion.features import FEATURE_SIGNS, FEATURES, NET_OUTPUT_SIGNS, NET_OUTPUTS, OUTPUTS

GUARD_MARGIN = 1.25
GUARD_QUANTILE = 0.999
DEFAULT_HIDDEN: tuple[int, ...] = (32, 32)
# Keeps sqrt differentiable at a zero force (N).
MAGNITUDE_EPS = 1e-9
# The gain on the Magic Formula stays within +-GAIN_LIMIT (a smooth tanh bound).
GAIN_LIMIT = 0.5


class FusionNet(nn.Module):
    """MLP correction g with the mirror-equivariant average and the friction guard (module docstring)."""

    # buffers (register_buffer below), declared for the type checker
    center: torch.Tensor
    scale: torch.Tensor
    feature_signs: torch.Tensor
    output_signs: torch.Tensor
    R0: torch.Tensor
    force_bound: torch.Tensor
    moment_bound: torch.Tensor
    measured: torch.Tensor
    keep: torch.Tensor

    def __init__(self, center: np.ndarray, scale: np.ndarray, R0: float, force_bound: float,
                 moment_bound: float, hidden: tuple[int, ...] = DEFAULT_HIDDEN,
                 unmeasured: tuple[str, ...] = ()) -> None:
        super().__init__()
        sizes = (len(FEATURES), *hidden)
        layers: list[nn.Module] = []
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(n_in, n_out), nn.Tanh()]
        last = nn.Linear(sizes[-1], len(NET_OUTPUTS))
        # Start at the Magic Formula: a zero correction until the data says otherwise.
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.mlp = nn.Sequential(*layers, last)
        self.hidden = tuple(hidden)
        self.register_buffer("center", torch.as_tensor(center, dtype=torch.float32))
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))
        self.register_buffer("feature_signs", torch.as_tensor(FEATURE_SIGNS, dtype=torch.float32))
        self.register_buffer("output_signs", torch.as_tensor(NET_OUTPUT_SIGNS, dtype=torch.float32))
        self.register_buffer("R0", torch.tensor(float(R0)))
        self.register_buffer("force_bound", torch.tensor(float(force_bound)))
        self.register_buffer("moment_bound", torch.tensor(float(moment_bound)))
        self.unmeasured = tuple(unmeasured)
        self.register_buffer("measured", torch.tensor([ch not in unmeasured for ch in OUTPUTS]))
        self.register_buffer("keep", torch.tensor([float(not any(n.endswith(ch) for ch in unmeasured))
                                                   for n in NET_OUTPUTS]))

    def correction(self, features: torch.Tensor) -> torch.Tensor:
        """(d, raw gain)(x): the group-averaged network output (N, 6); d in units of S (forces) and
        S*R0 (moment)."""
        z = (features - self.center) / self.scale
        mirrored = z.unsqueeze(0) * self.feature_signs.unsqueeze(1)          # (4, N, F)
        g = self.mlp(mirrored) * self.output_signs.unsqueeze(1)              # (4, N, 6)
        return g.mean(dim=0)

    def forward(self, features: torch.Tensor, pacejka: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """Fused (Fx, Fy, Mz), shape (N, 3); `pacejka` is the MF's (Fx, Fy, Mz), S the force scale."""
        d = self.correction(features) * self.keep
        gain = 1.0 + GAIN_LIMIT * torch.tanh(d[:, 3:] / GAIN_LIMIT)
        Fx = pacejka[:, 0] * gain[:, 0] + S * d[:, 0]
        Fy = pacejka[:, 1] * gain[:, 1] + S * d[:, 1]
        Mz = pacejka[:, 2] * gain[:, 2] + S * self.R0 * d[:, 2]
        magnitude = torch.sqrt(Fx * Fx + Fy * Fy + MAGNITUDE_EPS ** 2)
        radial = torch.clamp(self.force_bound * S / magnitude, max=1.0)
        moment_limit = self.moment_bound * S * self.R0
        Mz = torch.maximum(torch.minimum(Mz, moment_limit), -moment_limit)
        return torch.where(self.measured, torch.stack([Fx * radial, Fy * radial, Mz], dim=1), pacejka)


def guard_bounds(reference: np.ndarray, S: np.ndarray, R0: float) -> tuple[float, float]:
    """(B_F, B_M) from training references (N, 3: Fx, Fy, Mz): margin x the 99.9th percentile."""
    ref = np.asarray(reference, float)
    force_ratio = np.hypot(ref[:, 0], ref[:, 1]) / S
    moment_ratio = np.abs(ref[:, 2]) / (S * R0)
    return (GUARD_MARGIN * float(np.quantile(force_ratio, GUARD_QUANTILE)),
            GUARD_MARGIN * float(np.quantile(moment_ratio, GUARD_QUANTILE)))


def weight_names(hidden: tuple[int, ...]) -> list[str]:
    """State-dict names of the MLP's parameters, in layer order (as saved in the checkpoint)."""
    names = []
    for i in range(len(hidden) + 1):
        names += [f"mlp.{2 * i}.weight", f"mlp.{2 * i}.bias"]
    return names

"""The fusion network (torch): an ensemble of friction-relative residuals on the Magic Formula, with a
symmetry prior and a physics guard. `docs/FUSION.md` explains the structure and the reasons.

Residual on the Magic Formula, not a learned blend (per ensemble member k = 1..K):
    F_k = F_MF * (1 + g_k(x)) + S * d_k(x)          (Fx, Fy; S = max(mu_road Fz, 1 N), `features.py`)
    Mz_k = Mz_MF * (1 + g_M,k(x)) + S * R0 * d_M,k(x)
    g = GAIN_LIMIT * tanh(raw gain / GAIN_LIMIT)    (a bounded gain on the MF, |g| < GAIN_LIMIT)
The network sees the operating point and *both* model outputs (the brush output carries the
transient slip state, the MF the steady-state shape), so it can learn any blend, but it is not
limited to one: a convex blend w*F_MF + (1-w)*F_brush cannot correct an error that both models
share (a stiffness or friction mismatch against the real tyre), a residual can. Anchoring on the
MF keeps the fused output at the MF when the correction is zero (an untrained or saturated network
degrades to the better steady-state model, not to garbage), and making the correction relative to
S lets it transfer to road-friction levels absent from training. The gain term carries a
friction or stiffness mismatch as a ratio of the MF force, which the MF's own combined-slip
weighting then carries into combined slip.

Correction = symmetric part + asymmetric part (the symmetry is a prior, not a constraint).
With the mirror group G = {identity, kappa mirror, lateral mirror, both} acting on the features by
the signs in `features.FEATURE_SIGNS` and on the outputs by `features.NET_OUTPUT_SIGNS`, and h_s the
last hidden layer of the member's MLP evaluated on the mirrored features M_s x:
    (d, g)(x) = 1/4 * sum_{s in G} T_s (W h_s + b)   +   (A h_id + c)
The first term is exactly equivariant (odd corrections, even gains). The second, the asymmetric
head (A, c), reads the same hidden units of the unmirrored input, so it can represent any function
of x, in particular the zero-slip offsets of a real tyre (conicity, ply steer, rolling resistance,
residual aligning torque: MF's SHx, SVx, SHy, SVy, SHt, SSr) and asymmetric peaks. It starts at zero
and the training loss adds `asymmetry_prior * (|A|^2 + |c|^2)` per member: a Gaussian prior centred
on the symmetric model, which the data overrules where it shows an asymmetry (see `train.py`).

Ensemble: K members with independent initialisations, trained side by side on the same batches
(one batched matrix product per layer for all K and all four mirrors). The served force is the
guarded mean of the members' forces; their spread, scaled by a calibration fitted on validation
data (`uncertainty.py`), is the published standard deviation.

The physics guard on the fused force (exact, by construction): the horizontal force is scaled
radially so that |(Fx, Fy)| <= B_F * S (a friction circle with B_F = `force_bound`), and the moment
is clamped to |Mz| <= B_M * S * R0 (B_M = `moment_bound`). B_F and B_M are fixed when training
starts: GUARD_MARGIN times the 99.9th percentile of |F_ref|/S and |Mz_ref|/(S R0) on the training
data, and stored in the checkpoint.

Unmeasured channels (`channels.py`): a channel the training reference lacks has its correction
and gain held at zero (the friction circle sees the MF's value) and its output is the MF's.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tyre_node.fusion.features import DEFAULT_MEMBERS, FEATURE_SIGNS, FEATURES, NET_OUTPUT_SIGNS, NET_OUTPUTS, OUTPUTS

GUARD_MARGIN = 1.25
GUARD_QUANTILE = 0.999
DEFAULT_HIDDEN: tuple[int, ...] = (32, 32)
# Keeps sqrt differentiable at a zero force (N).
MAGNITUDE_EPS = 1e-9
# The gain on the Magic Formula stays within +-GAIN_LIMIT (a smooth tanh bound).
GAIN_LIMIT = 0.5


def _uniform(shape: tuple[int, ...], fan_in: int) -> nn.Parameter:
    """torch.nn.Linear's default initialisation, U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    bound = 1.0 / np.sqrt(fan_in)
    return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))


class FusionNet(nn.Module):
    """K MLP corrections (symmetric part + asymmetric head), their mean and the friction guard
    (module docstring). Layer l of member k: weights[l][k] is (out, in), as torch.nn.Linear."""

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
                 members: int = DEFAULT_MEMBERS, unmeasured: tuple[str, ...] = ()) -> None:
        super().__init__()
        sizes = (len(FEATURES), *hidden, len(NET_OUTPUTS))
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
            self.weights.append(_uniform((members, n_out, n_in), n_in))
            self.biases.append(_uniform((members, n_out), n_in))
        # Start at the Magic Formula: a zero correction until the data says otherwise.
        nn.init.zeros_(self.weights[-1])
        nn.init.zeros_(self.biases[-1])
        self.asym_weight = nn.Parameter(torch.zeros(members, len(NET_OUTPUTS), sizes[-2]))
        self.asym_bias = nn.Parameter(torch.zeros(members, len(NET_OUTPUTS)))
        self.hidden = tuple(hidden)
        self.members = members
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
        """(d, raw gain)(x) of every member, (K, N, 6): the mirror-averaged output plus the
        asymmetric head; d in units of S (forces) and S*R0 (moment)."""
        z = (features - self.center) / self.scale
        h = (z.unsqueeze(0) * self.feature_signs.unsqueeze(1)).unsqueeze(1)  # (4 mirrors, 1, N, F)
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = torch.tanh(h @ w.transpose(1, 2) + b.unsqueeze(1))         # (4, K, N, H)
        out = h @ self.weights[-1].transpose(1, 2) + self.biases[-1].unsqueeze(1)
        symmetric = (out * self.output_signs[:, None, None, :]).mean(dim=0)
        asymmetric = h[0] @ self.asym_weight.transpose(1, 2) + self.asym_bias.unsqueeze(1)
        return symmetric + asymmetric

    def member_forces(self, features: torch.Tensor, pacejka: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """Each member's unguarded (Fx, Fy, Mz), (K, N, 3)."""
        d = self.correction(features) * self.keep
        gain = 1.0 + GAIN_LIMIT * torch.tanh(d[..., 3:] / GAIN_LIMIT)
        unit = torch.stack([S, S, S * self.R0], dim=1)                          # (N, 3)
        return pacejka * gain + unit * d[..., :3]

    def guard(self, forces: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """The friction circle on (Fx, Fy) and the clamp on Mz, for (..., N, 3) forces."""
        Fx, Fy, Mz = forces[..., 0], forces[..., 1], forces[..., 2]
        magnitude = torch.sqrt(Fx * Fx + Fy * Fy + MAGNITUDE_EPS ** 2)
        radial = torch.clamp(self.force_bound * S / magnitude, max=1.0)
        moment_limit = self.moment_bound * S * self.R0
        Mz = torch.maximum(torch.minimum(Mz, moment_limit), -moment_limit)
        return torch.stack([Fx * radial, Fy * radial, Mz], dim=-1)

    def forward(self, features: torch.Tensor, pacejka: torch.Tensor, S: torch.Tensor,
                members: bool = False) -> torch.Tensor:
        """The served fused (Fx, Fy, Mz), (N, 3): the guarded mean of the members' forces; with
        `members`, each member's guarded forces (K, N, 3) instead (what each member is trained on)."""
        forces = self.member_forces(features, pacejka, S)
        return torch.where(self.measured, self.guard(forces if members else forces.mean(dim=0), S), pacejka)

    def asymmetry_penalty(self) -> torch.Tensor:
        """|A|^2 + |c|^2 summed over the members: the symmetry prior's log-density (up to scale)."""
        return (self.asym_weight ** 2).sum() + (self.asym_bias ** 2).sum()


def guard_bounds(reference: np.ndarray, S: np.ndarray, R0: float) -> tuple[float, float]:
    """(B_F, B_M) from training references (N, 3: Fx, Fy, Mz): margin x the 99.9th percentile."""
    ref = np.asarray(reference, float)
    force_ratio = np.hypot(ref[:, 0], ref[:, 1]) / S
    moment_ratio = np.abs(ref[:, 2]) / (S * R0)
    return (GUARD_MARGIN * float(np.quantile(force_ratio, GUARD_QUANTILE)),
            GUARD_MARGIN * float(np.quantile(moment_ratio, GUARD_QUANTILE)))

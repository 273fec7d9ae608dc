"""Serving a fusion checkpoint without torch: the numpy forward pass the node calls per message.

    fusion = load_fusion("config/fusion/default.safetensors")   # CheckpointError if unusable
    out = tyre_node.physics.wheel.step(model, state, inp, stamp_ns)
    Fx, Fy, Mz = fusion.fuse_output(inp, out)                    # one wheel sample (the node)
    Fx, Fy, Mz = fusion.fuse(inp, out.pacejka, out.brush, out.kappa_relaxed, out.alpha_relaxed)
    [(Fx, Fy, Mz), ...] = fusion.fuse_many([(inp, out.pacejka, out.brush, kr, ar), ...])  # one pass
    fused = fusion.fuse_batch(op, pacejka, brush, relaxed)       # (N, 3), the trainer / tests

`inp` is anything with the attributes Fz, kappa, alpha, gamma, Vx, P, phit, road_friction (e.g.
`tyre_node.physics.wheel.WheelInput` with Vx and P resolved to floats, as the node's parsed
states are). `pacejka` and `brush` are the models' outputs,
either (Fx, Fy, Fz, Mx, My, Mz) or (Fx, Fy, Mz); kappa_relaxed / alpha_relaxed are the transient
slip state the wheel evaluator carried to this sample (`WheelOutput.kappa_relaxed`, ...).
The computation is exactly `network.FusionNet.forward` in float64 (same features, mirror average,
guard); a test holds it equal to the torch forward.

Unknown road friction (issue 16 item 3): when a state carries no `road_friction`, the features are
relative to the profile's `defaults.road_friction` (1), which may be far from the road's. The network
cannot tell such a state from one on a road of that friction, and measured on the generalisation
suite (`tyre eval`, "Unknown road friction"), its Fx was then worse than the Magic Formula's in the
low-friction folds (and training on data with the channel hidden made the observed folds worse). So the learned
fusion falls back to the Magic Formula for such a state (`friction_fallback`, applied by the node and
by the suite): the fused force is never worse than the MF's when the friction is unknown.

A channel the checkpoint marks unmeasured (`Checkpoint.unmeasured`, `channels.py`: the training
reference lacked it) falls back to the Magic Formula: its correction and gain are zero (so the
friction circle sees the MF's value for it) and its output is the MF's, exactly, unclamped.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tyre_node.fusion.checkpoint import Checkpoint, CheckpointError, load_checkpoint
from tyre_node.fusion.features import (
    FEATURE_SIGNS,
    FEATURES,
    FORCE_SCALE_FLOOR,
    MU_FLOOR,
    NET_OUTPUT_SIGNS,
    NET_OUTPUTS,
    OUTPUTS,
    SLIP_SCALE,
    TyreConstants,
    build_features,
    force_scale,
)

__all__ = ["CheckpointError", "LearnedFusion", "load_fusion"]

MAGNITUDE_EPS = 1e-9  # as network.MAGNITUDE_EPS (not imported: that module needs torch)
GAIN_LIMIT = 0.5      # as network.GAIN_LIMIT
# A hidden unit with this pre-activation is exactly 1.0 after tanh (1 - tanh(40) ~ 4e-35, far below
# half an ulp of 1.0): the constant input that carries the next layer's bias (`_FoldedMirrorMLP`).
BIAS_UNIT_PREACTIVATION = 40.0


def _fxfymz(forces: Sequence[float] | np.ndarray) -> np.ndarray:
    """(…, 6) wrench or (…, 3) (Fx, Fy, Mz) -> (…, 3) (Fx, Fy, Mz)."""
    arr = np.asarray(forces, float)
    if arr.shape[-1] == 6:
        return arr[..., [0, 1, 5]]
    if arr.shape[-1] == 3:
        return arr
    raise ValueError(f"model output must have 6 (wrench) or 3 (Fx, Fy, Mz) entries, got {arr.shape[-1]}")


class LearnedFusion:
    """A validated checkpoint ready to fuse; immutable after construction."""

    def __init__(self, checkpoint: Checkpoint) -> None:
        t = checkpoint.tensors
        self.path: Path = checkpoint.path
        self.sha256: str = checkpoint.sha256
        self.features: tuple[str, ...] = FEATURES
        self.info: dict[str, Any] = checkpoint.info
        self.hidden = checkpoint.hidden
        n_layers = len(checkpoint.hidden) + 1
        self._weights = [np.ascontiguousarray(t[f"mlp.{2 * i}.weight"].T) for i in range(n_layers)]
        self._biases = [t[f"mlp.{2 * i}.bias"] for i in range(n_layers)]
        self.unmeasured: tuple[str, ...] = checkpoint.unmeasured
        self._measured = np.array([ch not in self.unmeasured for ch in OUTPUTS])
        self._fallback = tuple(bool(f) for f in ~self._measured)  # per (Fx, Fy, Mz): serve the MF's value
        keep = np.array([not any(name.endswith(ch) for ch in self.unmeasured) for name in NET_OUTPUTS])
        self._weights[-1] = self._weights[-1] * keep
        self._biases[-1] = self._biases[-1] * keep
        self._center = t["norm.center"]
        self._inv_scale = 1.0 / t["norm.scale"]
        fnomin, r0, nompres = (float(v) for v in t["tyre.constants"])
        self.constants = TyreConstants(fnomin, r0, nompres)
        self.force_bound, self.moment_bound = (float(v) for v in t["guard.bounds"])
        self._feature_signs = FEATURE_SIGNS[:, None, :]
        self._output_signs = NET_OUTPUT_SIGNS[:, None, :]
        self._folded = _FoldedMirrorMLP(self._weights, self._biases, self._center, self._inv_scale)

    @property
    def version(self) -> str:
        """Short id for diagnostics: the file name and the sha256 prefix."""
        return f"{self.path.name}@{self.sha256[:12]}"

    def correction(self, features: np.ndarray) -> np.ndarray:
        """(d, raw gain)(x) for raw features (N, F): the mirror-averaged MLP output (N, 6)."""
        z = (features - self._center) * self._inv_scale
        h = z[None, :, :] * self._feature_signs                      # (4, N, F)
        last = len(self._weights) - 1
        for i, (w, b) in enumerate(zip(self._weights, self._biases, strict=True)):
            h = h @ w + b
            if i < last:
                h = np.tanh(h)
        return (h * self._output_signs).mean(axis=0)

    def _guarded(self, pac: np.ndarray, d: np.ndarray, S: np.ndarray) -> np.ndarray:
        r0 = self.constants.R0
        gain = 1.0 + GAIN_LIMIT * np.tanh(d[:, 3:] / GAIN_LIMIT)
        Fx = pac[:, 0] * gain[:, 0] + S * d[:, 0]
        Fy = pac[:, 1] * gain[:, 1] + S * d[:, 1]
        Mz = pac[:, 2] * gain[:, 2] + S * r0 * d[:, 2]
        magnitude = np.sqrt(Fx * Fx + Fy * Fy + MAGNITUDE_EPS ** 2)
        radial = np.minimum(self.force_bound * S / magnitude, 1.0)
        limit = self.moment_bound * S * r0
        fused = np.stack([Fx * radial, Fy * radial, np.clip(Mz, -limit, limit)], axis=1)
        return np.where(self._measured, fused, pac)

    def fuse_batch(self, op: Mapping[str, np.ndarray], pacejka: np.ndarray, brush: np.ndarray,
                   relaxed: np.ndarray) -> np.ndarray:
        """Fused (Fx, Fy, Mz) for N samples: `op` maps OPERATING_POINT names to (N,) arrays,
        `relaxed` is (N, 2) kappa', alpha'."""
        pac, bru = _fxfymz(pacejka).reshape(-1, 3), _fxfymz(brush).reshape(-1, 3)
        x = build_features(op, pac, bru, relaxed, self.constants)
        S = force_scale(op["Fz"], op["road_friction"]) * np.ones(len(pac))
        return self._guarded(pac, self.correction(x), S)

    def fuse_output(self, inp: Any, out: Any) -> tuple[float, float, float]:
        """`fuse` from a `physics.wheel.WheelOutput` (pacejka, brush and the relaxed slips)."""
        return self.fuse(inp, out.pacejka, out.brush, out.kappa_relaxed, out.alpha_relaxed)

    def fuse(self, inp: Any, pacejka: Sequence[float], brush: Sequence[float], kappa_relaxed: float,
             alpha_relaxed: float) -> tuple[float, float, float]:
        """Fused (Fx, Fy, Mz) for one wheel sample (python floats; equal to `fuse_batch` up to
        float64 rounding)."""
        return self.fuse_many(((inp, pacejka, brush, kappa_relaxed, alpha_relaxed),))[0]

    def fuse_many(self, samples: Sequence[tuple[Any, Sequence[float], Sequence[float], float, float]]
                  ) -> list[tuple[float, float, float]]:
        """`fuse` for each (inp, pacejka, brush, kappa_relaxed, alpha_relaxed), with one pass of the
        folded network `_FoldedMirrorMLP` for all of them (the node's hot path: the states of one
        wake-up; the network's numpy calls then cost the same for 1 sample or 30)."""
        rows = [self._features(*sample) for sample in samples]
        corrections = self._folded.correction(np.array([features for features, _ in rows], dtype=float))
        return [self._guarded_one(scales, correction)
                for (_, scales), correction in zip(rows, corrections, strict=True)]

    def _features(self, inp: Any, pacejka: Sequence[float], brush: Sequence[float], kappa_relaxed: float,
                  alpha_relaxed: float) -> tuple[list[float], tuple[float, float, float, float, float]]:
        """The raw features in FEATURES order (as build_features) and the constant 1 that carries the
        bias; and (S, S R0, Pacejka Fx, Fy, Mz) for the guard."""
        pfx, pfy, pmz = _three(pacejka)
        bfx, bfy, bmz = _three(brush)
        c = self.constants
        Fz, mu = float(inp.Fz), float(inp.road_friction)
        # Conditional expressions instead of max()/min(): a builtin max costs ~0.3 us here, more than
        # the arithmetic; each is written to return exactly what max/min would (NaN included).
        S = mu * Fz
        S = FORCE_SCALE_FLOOR if FORCE_SCALE_FLOOR > S else S             # max(mu Fz, floor)
        ms = S * c.R0
        slip_unit = (MU_FLOOR if MU_FLOOR > mu else mu) * SLIP_SCALE      # max(mu, MU_FLOOR) * SLIP_SCALE
        atan = math.atan
        features = [atan(inp.kappa / slip_unit), atan(math.tan(inp.alpha) / slip_unit),
                    atan(kappa_relaxed / slip_unit), atan(math.tan(alpha_relaxed) / slip_unit),
                    inp.gamma, inp.phit, Fz / c.FNOMIN, inp.P / c.NOMPRES,
                    pfx / S, pfy / S, pmz / ms, bfx / S, bfy / S, bmz / ms, 1.0]
        return features, (S, ms, pfx, pfy, pmz)

    def _guarded_one(self, scales: tuple[float, float, float, float, float],
                     correction: Sequence[float]) -> tuple[float, float, float]:
        """`_guarded` for one sample, on python floats."""
        S, ms, pfx, pfy, pmz = scales
        dx, dy, dm, gx, gy, gm = correction
        tanh = math.tanh
        Fx = pfx * (1.0 + GAIN_LIMIT * tanh(gx / GAIN_LIMIT)) + S * dx
        Fy = pfy * (1.0 + GAIN_LIMIT * tanh(gy / GAIN_LIMIT)) + S * dy
        Mz = pmz * (1.0 + GAIN_LIMIT * tanh(gm / GAIN_LIMIT)) + ms * dm
        magnitude = math.sqrt(Fx * Fx + Fy * Fy + MAGNITUDE_EPS ** 2)
        radial = self.force_bound * S / magnitude
        radial = 1.0 if 1.0 < radial else radial                             # min(radial, 1)
        limit = self.moment_bound * ms
        Mz = -limit if -limit > Mz else Mz                                   # min(max(Mz, -limit), limit)
        Mz = limit if limit < Mz else Mz
        if True in self._fallback:
            fx, fy, fm = self._fallback
            return (pfx if fx else Fx * radial), (pfy if fy else Fy * radial), (pmz if fm else Mz)
        return Fx * radial, Fy * radial, Mz


class _FoldedMirrorMLP:
    """`LearnedFusion.correction` for the node's few samples at a time, with the normalisation, the
    four mirrors, the biases and the 1/4 of the group average folded into the weights once, so that
    a call is three matrix products and two tanh (at this size each numpy call costs more than its
    arithmetic).

    The network (`network.FusionNet.correction`) with M_s = diag(FEATURE_SIGNS[s]),
    T_s = diag(NET_OUTPUT_SIGNS[s]), D = diag(1 / scale), c = center, layers l = 1..L:
        h_s^0 = M_s D (x - c),   h_s^l = tanh(W_l h_s^(l-1) + b_l),
        (d, g)(x) = 1/4 sum_s T_s (W_L h_s^(L-1) + b_L).
    Folded:
    - every layer input carries a constant 1 (homogeneous coordinates), so a bias is one more row
      of its layer's matrix: [x, 1] for the features, and for the hidden layers one more unit whose
      pre-activation is BIAS_UNIT_PREACTIVATION, i.e. tanh = 1.0 exactly;
    - layer 1, all mirrors in one product of [x, 1] with a ((F+1) x 4(H_1+1)) matrix, because
          W_1 h_s^0 + b_1 = (W_1 M_s D) x + (b_1 - W_1 M_s D c);
    - hidden layers 2..L-1: W_l is the same for every mirror, so the (4, H+1) stack (one row per
      mirror) times the layer's matrix is one product, without a block diagonal's 4x wasted work;
    - last layer: 1/4 sum_s T_s (W_L h_s + b_L) = vec(h) A_L, block s of A_L = [W_L^T; b_L^T] T_s / 4.
    Only the float64 rounding order differs from `correction` (a test holds `fuse` equal to `fuse_batch`),
    except that a non-finite feature makes every output NaN (0 * inf on the bias unit's column); the
    node rejects non-finite states before they get here.
    The products are `ndarray.dot`, not `@`: at these sizes `@` (the matmul ufunc) measured 2-3x slower.
    """

    def __init__(self, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], center: np.ndarray,
                 inv_scale: np.ndarray) -> None:
        # weights[l] is W_l^T (inputs x outputs), as LearnedFusion stores them
        if len(weights) < 2:
            raise CheckpointError("the fusion network needs at least one hidden layer")
        if np.any(np.tanh(np.full(9, BIAS_UNIT_PREACTIVATION)) != 1.0):          # SIMD body and tail
            raise RuntimeError("this numpy's tanh does not saturate to 1.0; the bias unit needs it")
        w_first, b_first = weights[0], biases[0]
        self.first = np.hstack([_affine(msd[:, None] * w_first, b_first - (msd * center) @ w_first, True)
                                for msd in FEATURE_SIGNS * inv_scale])           # msd = diagonal of M_s D
        self.n_mirrors = len(FEATURE_SIGNS)
        self.hidden = [_affine(w, b, True) for w, b in zip(weights[1:-1], biases[1:-1], strict=True)]
        last = _affine(weights[-1], biases[-1], False)
        self.last = np.ascontiguousarray(np.vstack([last * (t / self.n_mirrors) for t in NET_OUTPUT_SIGNS]))

    def correction(self, x: np.ndarray) -> list[list[float]]:
        """(dFx, dFy, dMz, raw gain Fx, Fy, Mz) per row of the augmented raw features x (N, F + 1),
        each row [features, 1]."""
        n = x.shape[0]
        h = np.tanh(x.dot(self.first)).reshape(n * self.n_mirrors, -1)   # (4N, H_1 + 1): a row per mirror
        for w in self.hidden:
            h = np.tanh(h.dot(w))
        return h.reshape(n, -1).dot(self.last).tolist()


def _affine(w: np.ndarray, b: np.ndarray, bias_unit: bool) -> np.ndarray:
    """[[w], [b]] ((inputs + 1) x outputs): the layer x -> x w + b on [x, 1]; with `bias_unit` one more
    output column, 0 but for BIAS_UNIT_PREACTIVATION on the constant input (the next layer's 1)."""
    affine = np.vstack([w, b])
    if bias_unit:
        carry = np.zeros((affine.shape[0], 1))
        carry[-1, 0] = BIAS_UNIT_PREACTIVATION
        affine = np.hstack([affine, carry])
    return np.ascontiguousarray(affine)


ROAD_FRICTION_CHANNEL = "road_friction"


def friction_fallback(fused: Sequence[Any], pacejka: Sequence[Any], observed: Sequence[bool]) -> list[Any]:
    """The learned fusion's rule for unknown road friction (module docstring): each fused value where the
    state carried road_friction, the Magic Formula's where it did not."""
    return [f if o else p for f, p, o in zip(fused, pacejka, observed, strict=True)]


def _three(forces: Sequence[float]) -> tuple[float, float, float]:
    """(Fx, Fy, Mz) of a 6-entry wrench or a 3-entry (Fx, Fy, Mz)."""
    if len(forces) == 6:
        return float(forces[0]), float(forces[1]), float(forces[5])
    if len(forces) == 3:
        return float(forces[0]), float(forces[1]), float(forces[2])
    raise ValueError(f"model output must have 6 (wrench) or 3 (Fx, Fy, Mz) entries, got {len(forces)}")


def load_fusion(path: Path | str) -> LearnedFusion:
    """Load and validate a checkpoint for serving; raises `CheckpointError` with the reason."""
    return LearnedFusion(load_checkpoint(path))

"""Serving a fusion checkpoint without torch: the numpy forward pass the node calls per message.

    fusion = load_fusion("config/fusion/default.safetensors")   # CheckpointError if unusable
    out = tyre_node.physics.wheel.step(model, state, inp, stamp_ns, fusion.fusion_model)
    Fx, Fy, Mz = fusion.fuse(inp, out.pacejka, out.brush, *out.fusion_slips)  # one sample
    fused, std = fusion.predict_many([(inp, out.pacejka, out.brush, kr, ar), ...])  # one pass (the node)
    fused = fusion.fuse_batch(op, pacejka, brush, relaxed)       # (N, 3), the trainer / tests
    fused, std = fusion.predict_batch(op, pacejka, brush, relaxed)  # and the (N, 6) standard deviation

`inp` is anything with the attributes Fz, kappa, alpha, gamma, Vx, P, phit, road_friction (e.g.
`tyre_node.physics.wheel.WheelInput` with Vx and P resolved to floats, as the node's parsed
states are). `pacejka` and `brush` are the models' outputs,
either (Fx, Fy, Fz, Mx, My, Mz) or (Fx, Fy, Mz); kappa_relaxed / alpha_relaxed are the transient
slip state the wheel evaluator carried to this sample for the fused path (`WheelOutput.fusion_slips`:
at the checkpoint's `relaxation_scale`, through `fusion_model`; the node's own relaxed slips when
the scale is 1). `relaxed` in the batch calls is the same, replayed (`dataset.relaxed_by`).
The fused force is exactly `network.FusionNet.forward` in float64 (same features, ensemble,
mirror average, asymmetric head, guard); a test holds it equal to the torch forward. The standard
deviation, one per wrench component (Fx, Fy, Fz, Mx, My, Mz), is `uncertainty.calibrated_std` of
the members' spread, with the refit's parameter term when the checkpoint names unexcited names
(`refit_sigma`: one more refit MF point per name, `uncertainty.with_parameter_term`).

Unknown road friction (issue 16 item 3): when a state carries no `road_friction`, the features are
relative to the profile's `defaults.road_friction` (1), which may be far from the road's. The network
cannot tell such a state from one on a road of that friction, and measured on the generalisation
suite (`tyre eval`, "Unknown road friction"), its Fx was then worse than the Magic Formula's in the
low-friction folds (and training on data with the channel hidden made the observed folds worse). So the learned
fusion falls back to the Magic Formula for such a state (`friction_fallback`, applied by the node and
by the suite): the fused force is never worse than the MF's when the friction is unknown.

A channel the checkpoint marks unmeasured (`Checkpoint.unmeasured`, `channels.py`: the training
reference lacked it) falls back to the Magic Formula: its correction and gain are zero (so the
friction circle sees the MF's value for it, and the members do not spread) and its output is the
MF's, exactly, unclamped.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tyre_node.fusion.checkpoint import Checkpoint, CheckpointError, load_checkpoint
from tyre_node.fusion.features import (
    FEATURE_SIGNS,
    FORCE_SCALE_FLOOR,
    MU_FLOOR,
    NET_OUTPUT_SIGNS,
    NET_OUTPUTS,
    OUTPUTS,
    SLIP_SCALE,
    TyreConstants,
    build_features,
    force_scale,
    fxfymz,
)
from tyre_node.fusion.uncertainty import LEARNED_COMPONENTS, calibrated_std, with_parameter_term
from tyre_node.physics.state import FIELD_CHANNELS

__all__ = ["CheckpointError", "LearnedFusion", "load_fusion"]

MAGNITUDE_EPS = 1e-9  # as network.MAGNITUDE_EPS (not imported: that module needs torch)
GAIN_LIMIT = 0.5      # as network.GAIN_LIMIT
# A hidden unit with this pre-activation is exactly 1.0 after tanh (1 - tanh(40) ~ 4e-35, far below
# half an ulp of 1.0): the constant input that carries the next layer's bias (`_FoldedEnsemble`).
BIAS_UNIT_PREACTIVATION = 40.0

Sample = tuple[Any, Sequence[float], Sequence[float], float, float]


class LearnedFusion:
    """A validated checkpoint ready to fuse; immutable after construction."""

    def __init__(self, checkpoint: Checkpoint, model: Any = None) -> None:
        t = checkpoint.tensors
        self.path: Path = checkpoint.path
        self.sha256: str = checkpoint.sha256
        self.info: dict[str, Any] = checkpoint.info
        self.hidden = checkpoint.hidden
        self.members = int(t["mlp.0.weight"].shape[0])
        n_layers = len(checkpoint.hidden) + 1
        # per layer (K, inputs, outputs) and (K, outputs)
        self._weights = [np.ascontiguousarray(t[f"mlp.{2 * i}.weight"].transpose(0, 2, 1)) for i in range(n_layers)]
        self._biases = [t[f"mlp.{2 * i}.bias"] for i in range(n_layers)]
        self._asym_weight = np.ascontiguousarray(t["asym.weight"].transpose(0, 2, 1))
        self._asym_bias = t["asym.bias"]
        self.unmeasured: tuple[str, ...] = checkpoint.unmeasured
        self._measured = np.array([ch not in self.unmeasured for ch in OUTPUTS])
        self._fallback = tuple(bool(f) for f in ~self._measured)  # per (Fx, Fy, Mz): serve the MF's value
        keep = np.array([not any(name.endswith(ch) for ch in self.unmeasured) for name in NET_OUTPUTS])
        self._weights[-1] = self._weights[-1] * keep
        self._biases[-1] = self._biases[-1] * keep
        self._asym_weight = self._asym_weight * keep
        self._asym_bias = self._asym_bias * keep
        self._center = t["norm.center"]
        self._inv_scale = 1.0 / t["norm.scale"]
        fnomin, r0, nompres = (float(v) for v in t["tyre.constants"])
        self.constants = TyreConstants(fnomin, r0, nompres)
        self.force_bound, self.moment_bound = (float(v) for v in t["guard.bounds"])
        self.calibration = np.array(t["calibration.std"], float)
        self._calibration_rows = [tuple(row) for row in self.calibration.tolist()]
        self._unit = np.array([1.0, 1.0, r0])
        self._learned = list(LEARNED_COMPONENTS)
        self._folded = _FoldedEnsemble(self._weights, self._biases, self._asym_weight, self._asym_bias,
                                       self._center, self._inv_scale)
        # physics first (`refit.py`): the network's residual sits on the refit MF, which needs the base tyre
        self.refit: dict[str, float] = dict(checkpoint.refit)
        self.shrinkage: tuple[float | None, ...] = tuple(checkpoint.shrinkage)
        self._tau2 = [None if t is None else t * t for t in self.shrinkage]
        self._refit_mf: Any = None
        self._refit_point: Any = None
        self.refit_kappa: str = checkpoint.refit_kappa
        self.relaxation: str = checkpoint.relaxation
        node_relaxation = getattr(model, "relaxation", None)
        if node_relaxation is not None and node_relaxation != self.relaxation:
            raise CheckpointError(f"{checkpoint.path}: trained on the slips of the {self.relaxation} relaxation, the "
                                  f"wheel model's is {node_relaxation} (set transient.relaxation: {self.relaxation})")
        self.relaxation_scale: tuple[float, float] = checkpoint.relaxation_scale
        self.fusion_model: Any = None  # the wheel model the fused path's slips relax by; None: the node's own
        if self.relaxation_scale != (1.0, 1.0):
            if model is None:
                raise CheckpointError(f"{checkpoint.path}: it carries a relaxation scale "
                                      f"{list(self.relaxation_scale)}; load it with the node's wheel model")
            self.fusion_model = dataclasses.replace(model, relaxation_scale=self.relaxation_scale)
        self._transient = False
        if self.refit:
            if model is None:
                raise CheckpointError(f"{checkpoint.path}: it carries a refit Magic Formula "
                                      f"({len(self.refit)} values); load it with the node's wheel model (its tyre)")
            from tyre_node.fusion.refit import REFIT_OUTPUTS, refit_mf, relaxed_kappa

            self._transient = relaxed_kappa(self.refit_kappa, model)

            try:
                self._refit_mf = refit_mf(model.mf.tp, self.refit, model.use_mode)
            except ValueError as err:
                raise CheckpointError(f"{checkpoint.path}: {err}") from None
            self._refit_point = self._refit_mf.point_kernel(REFIT_OUTPUTS)
        # the parameter term of sigma (`uncertainty.py`): the refit MF with each unexcited name one sigma away
        self.refit_sigma: dict[str, float] = dict(checkpoint.refit_sigma)
        self._sigma_mfs: list[Any] = []
        if self.refit_sigma:
            try:
                self._sigma_mfs = [refit_mf(model.mf.tp, {**self.refit, name: model.mf.tp[name] + offset},
                                            model.use_mode) for name, offset in self.refit_sigma.items()]
            except (KeyError, ValueError) as err:
                raise CheckpointError(f"{checkpoint.path}: refit_sigma: {err}") from None
        self._sigma_points = [m.point_kernel(REFIT_OUTPUTS) for m in self._sigma_mfs]

    def correction(self, features: np.ndarray) -> np.ndarray:
        """(d, raw gain)(x) of every member for raw features (N, F): (N, K, 6), the mirror average
        plus the asymmetric head, written as `network.FusionNet.correction` (unfolded)."""
        z = (features - self._center) * self._inv_scale
        h = (z[None, :, :] * FEATURE_SIGNS[:, None, :])[:, None]                # (4, 1, N, F)
        for w, b in zip(self._weights[:-1], self._biases[:-1], strict=True):
            h = np.tanh(h @ w + b[:, None, :])                                   # (4, K, N, H)
        out = h @ self._weights[-1] + self._biases[-1][:, None, :]
        symmetric = (out * NET_OUTPUT_SIGNS[:, None, None, :]).mean(axis=0)
        asymmetric = h[0] @ self._asym_weight + self._asym_bias[:, None, :]
        return (symmetric + asymmetric).transpose(1, 0, 2)

    def combine(self, pacejka: np.ndarray, S: np.ndarray, correction: np.ndarray,
                fallback: np.ndarray | None = None,
                parameter: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(fused (N, 3), std (N, 6)) from the (refit) MF's (Fx, Fy, Mz) (N, 3), the force scale (N,) and
        the members' corrections (N, K, 6): each member's force, their guarded mean and calibrated spread
        (with the parameter variance `parameter` (N, 3) of `parameter_variance`, if given).
        An unmeasured channel serves `fallback` (the base MF's; default `pacejka`)."""
        forces = self.member_forces(pacejka, S, correction)
        variance = forces.var(axis=1)
        mean = self.shrunk(pacejka, forces.mean(axis=1), variance)
        spread = np.zeros((len(S), 6))   # Fz, Mx, My (the MF's) have no spread: their std is the floor b
        spread[:, self._learned] = variance
        std = calibrated_std(spread, self.calibration)
        if parameter is not None:
            std[:, self._learned] = with_parameter_term(std[:, self._learned], parameter * self._measured)
        return np.where(self._measured, self._guard(mean, S), pacejka if fallback is None else fallback), std

    def shrunk(self, pacejka: np.ndarray, mean: np.ndarray, variance: np.ndarray) -> np.ndarray:
        """The members' mean (N, 3) drawn towards the MF `pacejka` (N, 3) by the shrinkage, per channel
        w = tau^2 / (tau^2 + var_k F_k): the posterior mean of a correction with prior N(0, tau^2) given the
        ensemble's estimate of variance var (`uncertainty.fit_shrinkage`; tau None: w = 1, tau 0: w = 0)."""
        out = np.array(mean, float)
        for c, tau2 in enumerate(self._tau2):
            if tau2 is not None:
                w = tau2 / (tau2 + variance[:, c]) if tau2 > 0.0 else 0.0
                out[:, c] = pacejka[:, c] + w * (mean[:, c] - pacejka[:, c])
        return out

    def mf_forces(self, op: Mapping[str, np.ndarray], pacejka: np.ndarray, relaxed: np.ndarray) -> np.ndarray:
        """(N, 3) the MF the residual sits on: the refit MF (`refit.refit_forces`), or the base MF's
        (Fx, Fy, Mz) `pacejka` when the checkpoint carries no refit."""
        if self._refit_mf is None:
            return fxfymz(pacejka).reshape(-1, 3)
        from tyre_node.fusion.refit import refit_forces

        full = _broadcast(op, len(fxfymz(pacejka).reshape(-1, 3)))
        return refit_forces(self._refit_mf, full, relaxed, self._transient)

    def parameter_variance(self, op: Mapping[str, np.ndarray], pac: np.ndarray, relaxed: np.ndarray) -> np.ndarray:
        """(N, 3) sum over the unexcited names of (F at the name one sigma away - F)^2, F the refit MF's
        (Fx, Fy, Mz) `pac` at these inputs (`uncertainty.py`, the parameter term); zeros without any."""
        out = np.zeros_like(pac)
        if self._sigma_mfs:
            from tyre_node.fusion.refit import refit_forces

            full = _broadcast(op, len(pac))
            for mf in self._sigma_mfs:
                out += (refit_forces(mf, full, relaxed, self._transient) - pac) ** 2
        return out

    def member_forces(self, pacejka: np.ndarray, S: np.ndarray, correction: np.ndarray) -> np.ndarray:
        """Each member's unguarded (Fx, Fy, Mz), (N, K, 3), as `network.FusionNet.member_forces`."""
        gain = 1.0 + GAIN_LIMIT * np.tanh(correction[..., 3:] / GAIN_LIMIT)
        return pacejka[:, None, :] * gain + (S[:, None] * self._unit)[:, None, :] * correction[..., :3]

    def _guard(self, forces: np.ndarray, S: np.ndarray) -> np.ndarray:
        Fx, Fy, Mz = forces[:, 0], forces[:, 1], forces[:, 2]
        magnitude = np.sqrt(Fx * Fx + Fy * Fy + MAGNITUDE_EPS ** 2)
        radial = np.minimum(self.force_bound * S / magnitude, 1.0)
        limit = self.moment_bound * S * self.constants.R0
        return np.stack([Fx * radial, Fy * radial, np.clip(Mz, -limit, limit)], axis=1)

    def predict_batch(self, op: Mapping[str, np.ndarray], pacejka: np.ndarray, brush: np.ndarray,
                      relaxed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(fused (N, 3) Fx, Fy, Mz; std (N, 6) Fx, Fy, Fz, Mx, My, Mz) for N samples: `op` maps
        OPERATING_POINT names to (N,) arrays, `relaxed` is (N, 2) kappa', alpha'."""
        base, bru = fxfymz(pacejka).reshape(-1, 3), fxfymz(brush).reshape(-1, 3)
        pac = self.mf_forces(op, base, relaxed)
        x = build_features(op, pac, bru, relaxed, self.constants)
        S = force_scale(op["Fz"], op["road_friction"]) * np.ones(len(pac))
        rel = np.asarray(relaxed, float).reshape(-1, 2)
        parameter = self.parameter_variance(op, pac, rel) if self._sigma_mfs else None
        return self.combine(pac, S, self.correction(x), base, parameter)

    def fuse_batch(self, op: Mapping[str, np.ndarray], pacejka: np.ndarray, brush: np.ndarray,
                   relaxed: np.ndarray) -> np.ndarray:
        """Fused (Fx, Fy, Mz) for N samples (`predict_batch` without the standard deviation)."""
        return self.predict_batch(op, pacejka, brush, relaxed)[0]

    def fuse(self, inp: Any, pacejka: Sequence[float], brush: Sequence[float], kappa_relaxed: float,
             alpha_relaxed: float) -> tuple[float, float, float]:
        """Fused (Fx, Fy, Mz) for one wheel sample (python floats; equal to `fuse_batch` up to
        float64 rounding)."""
        return self.fuse_many(((inp, pacejka, brush, kappa_relaxed, alpha_relaxed),))[0]

    def fuse_many(self, samples: Sequence[Sample]) -> list[tuple[float, float, float]]:
        """`fuse` for each (inp, pacejka, brush, kappa_relaxed, alpha_relaxed), in one pass."""
        return self.predict_many(samples)[0]

    def predict_many(self, samples: Sequence[Sample]) -> tuple[list[tuple[float, float, float]], list[list[float]]]:
        """(fused (Fx, Fy, Mz), std (6)) for each (inp, pacejka, brush, kappa_relaxed, alpha_relaxed),
        with one pass of the folded ensemble `_FoldedEnsemble` for all of them (the node's hot path:
        the states of one wake-up; its numpy calls then cost about the same for 1 sample or 30)."""
        rows = [self._features(*sample) for sample in samples]
        corrections = self._folded.correction(np.array([features for features, _ in rows], dtype=float))
        fused, std = [], []
        members_major = corrections.reshape(len(rows), -1).tolist()          # per sample: member 0's 6, member 1's, ...
        for (_, scales), correction in zip(rows, members_major, strict=True):
            f, s = self._combine_one(scales, correction)
            fused.append(f)
            std.append(s)
        return fused, std

    def _combine_one(self, scales: tuple[float, ...], correction: Sequence[float]
                     ) -> tuple[tuple[float, float, float], list[float]]:
        """`combine` for one sample on python floats: at the node's few samples per call a numpy
        pass over (N, K, 6) measured 3-4x slower than this loop (`bench_fusion`), because every numpy
        call costs more than its arithmetic. `correction` is the sample's K x 6 values, member-major;
        `scales` is (S, the (refit) MF's Fx, Fy, Mz, the base MF's Fx, Fy, Mz, the parameter variance of
        Fx, Fy, Mz)."""
        S, pfx, pfy, pmz, bfx, bfy, bmz, vfx, vfy, vmz = scales
        tanh = math.tanh
        unit = (S, S, S * self.constants.R0)
        pac = (pfx, pfy, pmz)
        k_inv = 1.0 / self.members
        mean, var = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for c in range(3):
            p, u = pac[c], unit[c]
            forces = [p * (1.0 + GAIN_LIMIT * tanh(correction[j + 3] / GAIN_LIMIT)) + u * correction[j]
                      for j in range(c, 6 * self.members, 6)]
            m = sum(forces) * k_inv
            v = sum((f - m) * (f - m) for f in forces) * k_inv       # population variance, two-pass
            tau2 = self._tau2[c]
            if tau2 is not None:                                     # `shrunk`, on floats
                m = p + (tau2 / (tau2 + v) if tau2 > 0.0 else 0.0) * (m - p)
            mean[c] = m
            var[c] = v
        Fx, Fy, Mz = mean
        magnitude = math.sqrt(Fx * Fx + Fy * Fy + MAGNITUDE_EPS ** 2)
        radial = self.force_bound * S / magnitude
        radial = 1.0 if 1.0 < radial else radial                             # min(radial, 1)
        limit = self.moment_bound * unit[2]
        Mz = -limit if -limit > Mz else Mz                                   # min(max(Mz, -limit), limit)
        Mz = limit if limit < Mz else Mz
        fused = (Fx * radial, Fy * radial, Mz)
        if True in self._fallback:
            fx, fy, fm = self._fallback
            fused = (bfx if fx else fused[0], bfy if fy else fused[1], bmz if fm else fused[2])
        (ax, bx), (ay, by), (_, bz), (_, bmx), (_, bmy), (am, bm) = self._calibration_rows
        sqrt = math.sqrt
        if True in self._fallback:   # the parameter term is the refit MF's: not on an MF fallback
            vfx, vfy, vmz = (0.0 if f else v for f, v in zip(self._fallback, (vfx, vfy, vmz), strict=True))
        std = [sqrt(ax * ax * var[0] + bx * bx + vfx), sqrt(ay * ay * var[1] + by * by + vfy), bz, bmx, bmy,
               sqrt(am * am * var[2] + bm * bm + vmz)]
        return fused, std

    def _features(self, inp: Any, pacejka: Sequence[float], brush: Sequence[float], kappa_relaxed: float,
                  alpha_relaxed: float) -> tuple[list[float], tuple[float, ...]]:
        """The raw features in FEATURES order (as build_features) and the constant 1 that carries the
        bias; and (S, the (refit) MF's Fx, Fy, Mz, the base MF's Fx, Fy, Mz, the parameter variance of
        Fx, Fy, Mz)."""
        base = _three(pacejka)
        bfx, bfy, bmz = _three(brush)
        c = self.constants
        Fz, mu = float(inp.Fz), float(inp.road_friction)
        if self._refit_point is None:
            pfx, pfy, pmz = base
        else:  # one compiled MF point at (kappa or kappa', alpha'): `refit.refit_forces` for a batch
            pfx, pfy, pmz = self._refit_point(Fz, kappa_relaxed if self._transient else inp.kappa, alpha_relaxed,
                                              inp.gamma, inp.phit, inp.Vx, inp.P, None, mu)
        vfx = vfy = vmz = 0.0
        for point in self._sigma_points:   # `parameter_variance`, one point per unexcited name
            qfx, qfy, qmz = point(Fz, kappa_relaxed if self._transient else inp.kappa, alpha_relaxed,
                                  inp.gamma, inp.phit, inp.Vx, inp.P, None, mu)
            vfx, vfy, vmz = vfx + (qfx - pfx) ** 2, vfy + (qfy - pfy) ** 2, vmz + (qmz - pmz) ** 2
        # Conditional expressions instead of max()/min(): a builtin max costs ~0.3 us here, more than
        # the arithmetic; each is written to return exactly what max/min would (NaN included).
        S = mu * Fz
        S = FORCE_SCALE_FLOOR if FORCE_SCALE_FLOOR > S else S             # max(mu Fz, floor)
        ms = S * c.R0
        slip_unit = (MU_FLOOR if MU_FLOOR > mu else mu) * SLIP_SCALE      # max(mu, MU_FLOOR) * SLIP_SCALE
        atan, tan = math.atan, math.tan
        tan_alpha, tan_relaxed = tan(inp.alpha), tan(alpha_relaxed)
        features = [atan(inp.kappa / slip_unit), atan(tan_alpha / slip_unit),
                    atan(kappa_relaxed / slip_unit), atan(tan_relaxed / slip_unit),
                    inp.gamma, inp.phit, Fz / c.FNOMIN, inp.P / c.NOMPRES,
                    pfx / S, pfy / S, pmz / ms, bfx / S, bfy / S, bmz / ms,
                    atan((inp.kappa - kappa_relaxed) / slip_unit), atan((tan_alpha - tan_relaxed) / slip_unit), 1.0]
        return features, (S, pfx, pfy, pmz, *base, vfx, vfy, vmz)


class _FoldedEnsemble:
    """`LearnedFusion.correction` for the node's few samples at a time, with the normalisation, the
    four mirrors, the biases, the 1/4 of the group average and the asymmetric head folded into the
    weights once, and the K members stacked, so that a call is three batched matrix products and two
    tanh for the whole ensemble (at this size each numpy call costs more than its arithmetic; K
    separate passes would multiply the calls by K).

    The network (`network.FusionNet.correction`) of member k with M_s = diag(FEATURE_SIGNS[s]),
    T_s = diag(NET_OUTPUT_SIGNS[s]), D = diag(1 / scale), c = center, layers l = 1..L:
        h_sk^0 = M_s D (x - c),   h_sk^l = tanh(W_lk h_sk^(l-1) + b_lk),
        (d, g)_k(x) = 1/4 sum_s T_s (W_Lk h_sk^(L-1) + b_Lk) + A_k h_(id)k^(L-1) + c_k.
    Folded, per member k (a stack over k, multiplied by one `np.matmul` per layer):
    - every layer input carries a constant 1 (homogeneous coordinates), so a bias is one more row
      of its layer's matrix: [x, 1] for the features, and for the hidden layers one more unit whose
      pre-activation is BIAS_UNIT_PREACTIVATION, i.e. tanh = 1.0 exactly;
    - layer 1, all four mirrors in one ((F+1) x 4(H_1+1)) matrix, because
      W_1k h_s^0 + b_1k = (W_1k M_s D) x + (b_1k - W_1k M_s D c): [x, 1] (N, F+1) against the
      (K, F+1, 4(H_1+1)) stack gives (K, N, 4(H_1+1)), which is (K, 4N, H_1+1) without a copy (a row
      per sample and mirror);
    - hidden layers 2..L-1: (K, 4N, H+1) times the (K, H+1, H'+1) stack of the members' layers;
    - last layer: per sample the row vec(h) (4(H+1)) of member k times its (4(H+1) x 6) matrix, whose
      block s is [W_Lk^T; b_Lk^T] T_s / 4 (+ [A_k^T; c_k^T] for s = identity).
    No array is copied between the products (`bench_fusion` measured the alternatives: a block
    diagonal matrix for the members does K times the arithmetic; one wide product per layer needs a
    transposed copy between layers).
    Only the float64 rounding order differs from `correction` (a test holds `fuse` equal to `fuse_batch`),
    except that a non-finite feature makes every output NaN (0 * inf on the bias unit's column); the
    node rejects non-finite states before they get here.
    """

    def __init__(self, weights: Sequence[np.ndarray], biases: Sequence[np.ndarray], asym_weight: np.ndarray,
                 asym_bias: np.ndarray, center: np.ndarray, inv_scale: np.ndarray) -> None:
        # weights[l] is (K, inputs, outputs), biases[l] (K, outputs), as LearnedFusion stores them
        if len(weights) < 2:
            raise CheckpointError("the fusion network needs at least one hidden layer")
        if np.any(np.tanh(np.full(9, BIAS_UNIT_PREACTIVATION)) != 1.0):          # SIMD body and tail
            raise RuntimeError("this numpy's tanh does not saturate to 1.0; the bias unit needs it")
        self.members = weights[0].shape[0]
        self.n_mirrors = len(FEATURE_SIGNS)
        self.first = np.stack([np.hstack([_affine(msd[:, None] * w, b - (msd * center) @ w, True)
                                          for msd in FEATURE_SIGNS * inv_scale])  # msd = diagonal of M_s D
                               for w, b in zip(weights[0], biases[0], strict=True)])
        self.hidden = [np.stack([_affine(w, b, True) for w, b in zip(wl, bl, strict=True)])     # (K, H + 1, H' + 1)
                       for wl, bl in zip(weights[1:-1], biases[1:-1], strict=True)]
        last = []
        for k in range(self.members):
            member = _affine(weights[-1][k], biases[-1][k], False)
            blocks = [member * (signs / self.n_mirrors) for signs in NET_OUTPUT_SIGNS]
            blocks[0] = blocks[0] + _affine(asym_weight[k], asym_bias[k], False)  # mirror 0 is the identity
            last.append(np.vstack(blocks))
        self.last = np.ascontiguousarray(np.stack(last))                           # (K, 4(H + 1), 6)

    def correction(self, x: np.ndarray) -> np.ndarray:
        """(N, K, 6): (dFx, dFy, dMz, raw gain Fx, Fy, Mz) of each member per row of the augmented raw
        features x (N, F + 1), each row [features, 1] (a view of a (K, N, 6) array)."""
        n = x.shape[0]
        h = np.tanh(np.matmul(x, self.first)).reshape(self.members, n * self.n_mirrors, -1)  # (K, 4N, H_1 + 1)
        for w in self.hidden:
            h = np.tanh(np.matmul(h, w))
        return np.matmul(h.reshape(self.members, n, -1), self.last).transpose(1, 0, 2)


def _affine(w: np.ndarray, b: np.ndarray, bias_unit: bool) -> np.ndarray:
    """[[w], [b]] ((inputs + 1) x outputs): the layer x -> x w + b on [x, 1]; with `bias_unit` one more
    output column, 0 but for BIAS_UNIT_PREACTIVATION on the constant input (the next layer's 1)."""
    affine = np.vstack([w, b])
    if bias_unit:
        carry = np.zeros((affine.shape[0], 1))
        carry[-1, 0] = BIAS_UNIT_PREACTIVATION
        affine = np.hstack([affine, carry])
    return np.ascontiguousarray(affine)


ROAD_FRICTION_CHANNEL = FIELD_CHANNELS["road_friction"]  # the state channel; without it, friction is unknown


def _broadcast(op: Mapping[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The MF's inputs of `op` as (n,) arrays (a scalar entry, e.g. one pressure, broadcast)."""
    return {k: np.broadcast_to(np.asarray(op[k], float), (n,))
            for k in ("Fz", "kappa", "alpha", "gamma", "phit", "Vx", "P", "road_friction")}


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


def load_fusion(path: Path | str, model: Any = None) -> LearnedFusion:
    """Load and validate a checkpoint for serving; raises `CheckpointError` with the reason. A checkpoint
    with a refit MF needs the node's wheel model (`physics.wheel.WheelModel`: its MF's tyre and use_mode,
    and `pacejka_transient`, the slips the MF is evaluated at)."""
    return LearnedFusion(load_checkpoint(path), model)

"""The math namespace the Magic Formula equations are written against.

Every equation module does ``from ._xp import sin, cos, where, ...`` and so runs on numpy arrays.
`kernel.py` re-binds the very same function code to `SCALAR` (python floats, `math`), which is how
the one-wheel hot path stays fast without a second copy of any formula. Equation code may only use
these names, operators and ``abs``; it must not import numpy itself.
"""
from __future__ import annotations

import math

import numpy as np

EPS = float(np.finfo(float).eps)  # MATLAB's eps, used where MFeval adds it
PI = math.pi


def _sign1_array(x):
    return np.where(x < 0.0, -1.0, 1.0)


def _safe_div_array(a, b):
    return np.true_divide(a, b)


def _cos_atan_array(x):
    return 1.0 / np.sqrt(1.0 + x * x)


ARRAY: dict[str, object] = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "atan": np.arctan, "acos": np.arccos,
    "cosh": np.cosh, "acosh": np.arccosh, "exp": np.exp, "sqrt": np.sqrt, "log10": np.log10, "where": np.where,
    "sign": np.sign,
    "sign1": _sign1_array, "any_": np.any, "all_": np.all, "safe_div": _safe_div_array,
    "cos_atan": _cos_atan_array, "minimum": np.minimum, "maximum": np.maximum, "PI": PI, "EPS": EPS,
}


def _where_scalar(condition, a, b):
    return a if condition else b


def _sign_scalar(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0 * x)  # 0 stays 0, NaN stays NaN


def _sign1_scalar(x):
    return -1.0 if x < 0.0 else 1.0


def _cos_atan_scalar(x):
    return 1.0 / math.sqrt(1.0 + x * x)


def _minimum_scalar(a, b):
    return b if a > b else a  # NaN in a stays NaN, like np.minimum


def _maximum_scalar(a, b):
    return b if a < b else a


def _safe_div_scalar(a, b):
    if b != 0.0:
        return a / b
    return math.copysign(math.inf, a) if a != 0.0 else math.nan


SCALAR: dict[str, object] = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "atan": math.atan, "acos": math.acos,
    "cosh": math.cosh, "acosh": math.acosh, "exp": math.exp, "sqrt": math.sqrt, "log10": math.log10,
    "where": _where_scalar,
    "sign": _sign_scalar, "sign1": _sign1_scalar, "any_": bool, "all_": bool,
    "safe_div": _safe_div_scalar, "cos_atan": _cos_atan_scalar, "minimum": _minimum_scalar,
    "maximum": _maximum_scalar, "PI": PI, "EPS": EPS,
}

sin = np.sin
cos = np.cos
tan = np.tan
atan = np.arctan
acos = np.arccos
cosh = np.cosh
acosh = np.arccosh
exp = np.exp
sqrt = np.sqrt
log10 = np.log10
where = np.where
sign = np.sign
sign1 = _sign1_array
any_ = np.any
all_ = np.all
safe_div = _safe_div_array
cos_atan = _cos_atan_array  # cos(atan(x)) = 1/sqrt(1 + x^2), exactly; one sqrt instead of two trig calls
minimum = np.minimum
maximum = np.maximum

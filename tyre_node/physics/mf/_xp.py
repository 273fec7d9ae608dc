"""The math namespace the Magic Formula equations are written against.

Every equation module does ``from ._xp import sin, cos, where, ...`` and so runs on numpy arrays as
written (the batch path). `kernel.py` compiles the very same functions with numba for one operating
point; the two helpers whose numpy form returns arrays (``where``, ``sign1``) get their scalar
meaning there. Equation code may only use these names, operators and ``abs``; it must not import
numpy itself.
"""
from __future__ import annotations

import math

import numpy as np

EPS = float(np.finfo(float).eps)  # MATLAB's eps, used where MFeval adds it
PI = math.pi
INF = math.inf
NAN = math.nan


def where(condition, a, b):
    """np.where (a function of our own, so that kernel.py can give numba its scalar form)."""
    return np.where(condition, a, b)


def sign1(x):
    """sign(x) with sign(0) = 1: MFeval's guard against dividing by a zero epsilon term."""
    return np.where(x < 0.0, -1.0, 1.0)


def safe_div(a, b):
    """a / b with numpy's inf/nan for a zero b (no exception on either path)."""
    return np.true_divide(a, b)


def cos_atan(x):
    """cos(atan(x)) = 1/sqrt(1 + x^2), exactly; one sqrt instead of two trig calls."""
    return 1.0 / np.sqrt(1.0 + x * x)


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
sign = np.sign
any_ = np.any
all_ = np.all
minimum = np.minimum
maximum = np.maximum

"""Argument checks of the public numerical functions (one-line
:class:`~scp_dzone.errors.SettingsError`).

Shared by :mod:`scp_dzone.maths.disk` and :mod:`scp_dzone.maths.risk`: each check names the
argument,
shows the offending value and states the rule, and returns the value as a float array.
"""

from __future__ import annotations

import numpy as np

from scp_dzone.errors import SettingsError

__all__ = ["COND_MAX", "covariance", "nonzero_unit", "positive", "show", "vec2"]

#: Largest accepted condition number of a 2×2 covariance (beyond it Σ is numerically
#: singular for the disk integral: its node count grows like √cond).
COND_MAX = 1e8


def show(v):
    """A short repr of an offending value for the one-line error."""
    v = np.asarray(v)
    return v.tolist() if v.size <= 8 else f"<array of shape {v.shape}>"


def vec2(name, value):
    """A finite float array of shape (..., 2)."""
    v = np.asarray(value, dtype=float)
    if v.ndim < 1 or v.shape[-1] != 2:
        raise SettingsError(name, show(v), f"must have shape (..., 2), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise SettingsError(name, show(v), "must be finite (no NaN or inf)")
    return v


def positive(name, value, *, allow_zero=False, allow_inf=False):
    """A float array of positive (or non-negative) entries, finite unless ``allow_inf``."""
    v = np.asarray(value, dtype=float)
    ok = ((v >= 0) if allow_zero else (v > 0)) & (np.isfinite(v) | allow_inf)
    if not np.all(ok):  # NaN fails every comparison
        rule = ("must be >= 0" if allow_zero else "must be > 0") + ("" if allow_inf else ", finite")
        raise SettingsError(name, show(v[~ok] if v.ndim else v), rule)
    return v


def covariance(name, value):
    """(S11, S12, S22) of a batch of symmetric positive definite 2×2 matrices."""
    S = np.asarray(value, dtype=float)
    if S.ndim < 2 or S.shape[-2:] != (2, 2):
        raise SettingsError(name, show(S), f"must have shape (..., 2, 2), got {S.shape}")
    if not np.all(np.isfinite(S)):
        raise SettingsError(name, show(S), "must be finite (no NaN or inf)")
    S11, S12, S21, S22 = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    asym = np.abs(S12 - S21) > 1e-10 * (np.abs(S11) + np.abs(S22))
    if np.any(asym):
        raise SettingsError(name, show(S[asym][0] if S.ndim > 2 else S), "must be symmetric")
    S12 = 0.5 * (S12 + S21)
    det, lmax = S11 * S22 - S12 * S12, 0.5 * (S11 + S22) + np.hypot(0.5 * (S11 - S22), S12)
    bad = ~((S11 > 0) & (lmax * lmax <= COND_MAX * det))  # λmax/λmin = λmax²/det > 0
    if np.any(bad):
        rule = f"must be positive definite, condition number <= {COND_MAX:.0e}"
        raise SettingsError(name, show(S[bad][0] if S.ndim > 2 else S), rule)
    return S11, S12, S22


def nonzero_unit(name, a):
    """a/‖a‖ along the last axis; a zero vector is an error."""
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise SettingsError(name, show(a), "must be a non-zero vector")
    return a / n

"""The thesis's transducer maps (section 4-1) on sampled signals: sampler, linear interpolator, quantizer,
eventifier.

These are what the contracts are written in: P1 compares the plant with the *linear periodic interpolator*
``T_T`` of the mid-level samples (definition 4-1.3), P2 reads the mid-level trajectory through the
*quantizer* ``Q_P`` and the *eventifier* ``E`` (definitions 4-1.4 to 4-1.7).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import TypeVar

import numpy as np

from hiercon_mj.planning.workspace import Workspace

H = TypeVar("H", bound=Hashable)


def linear_interpolate(t_samples: np.ndarray, x_samples: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``T_T``: the piecewise-linear signal through ``x_samples`` ``(K, d)`` at ``t_samples`` ``(K,)``.

    Evaluated at ``t`` ``(n,)``; times outside ``[t_samples[0], t_samples[-1]]`` give NaN rows (the
    interpolator is not defined there). Returns ``(n, d)``.
    """
    ts = np.asarray(t_samples, dtype=float)
    xs = np.asarray(x_samples, dtype=float)
    tq = np.asarray(t, dtype=float)
    if ts.ndim != 1 or xs.ndim != 2 or len(ts) != len(xs):
        raise ValueError(f"`t_samples` (K,) and `x_samples` (K, d) must match, got {ts.shape} and {xs.shape}")
    out = np.full((len(tq), xs.shape[1]), np.nan)
    if len(ts) == 0:
        return out
    if len(ts) == 1:
        hit = np.abs(tq - ts[0]) <= 1e-9
        out[hit] = xs[0]
        return out
    ok = (tq >= ts[0] - 1e-9) & (tq <= ts[-1] + 1e-9)
    for j in range(xs.shape[1]):
        out[ok, j] = np.interp(tq[ok], ts, xs[:, j])
    return out


def sample(t: np.ndarray, x: np.ndarray, t_samples: np.ndarray, *, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``S_T``: the values of the signal ``x`` ``(n, d)`` (at times ``t`` ``(n,)``) at ``t_samples``.

    A sample time is matched by the signal sample nearest to it within ``tol`` [s]; returns
    ``(mask (K,), values (K, d))`` where ``mask`` says which sample times had a signal sample.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    ts = np.asarray(t_samples, dtype=float)
    vals = np.full((len(ts), x.shape[1] if x.ndim == 2 else 1), np.nan)
    mask = np.zeros(len(ts), dtype=bool)
    if len(t) == 0:
        return mask, vals
    idx = np.clip(np.searchsorted(t, ts), 0, len(t) - 1)
    left = np.clip(idx - 1, 0, len(t) - 1)
    best = np.where(np.abs(t[left] - ts) < np.abs(t[idx] - ts), left, idx)
    mask = np.abs(t[best] - ts) <= tol
    vals[mask] = x[best[mask]]
    return mask, vals


def quantize(points: np.ndarray, workspace: Workspace) -> list[str | None]:
    """``Q_P``: the cell of each point ``(n, 2)`` (first cell in workspace order on a shared edge; None outside)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    out: list[str | None] = [None] * len(p)
    todo = np.ones(len(p), dtype=bool)
    for c in workspace.cells:
        if not todo.any():
            break
        A, b = c.polytope.A, c.polytope.b
        hit = todo & np.all(p @ A.T <= b + 1e-9, axis=1)
        for i in np.flatnonzero(hit):
            out[i] = c.name
        todo &= ~hit
    return out


def eventify(symbols: Sequence[H]) -> list[H]:
    """``E``: drop repeated consecutive symbols (``[a, a, b, b, a] → [a, b, a]``)."""
    out: list[H] = []
    for s in symbols:
        if not out or s != out[-1]:
            out.append(s)
    return out


def eventify_with_index(symbols: Sequence[H]) -> list[tuple[int, H]]:
    """Like :func:`eventify`, with the index at which each symbol starts."""
    out: list[tuple[int, H]] = []
    for i, s in enumerate(symbols):
        if not out or s != out[-1][1]:
            out.append((i, s))
    return out


def max_dwell(symbols: Sequence[Hashable]) -> int:
    """Longest run of one symbol (the ``l`` of the l-inverse eventifier ``E_l^{-1}`` the signal is in)."""
    best = run = 0
    prev: object = object()
    for s in symbols:
        run = run + 1 if s == prev else 1
        prev = s
        best = max(best, run)
    return best

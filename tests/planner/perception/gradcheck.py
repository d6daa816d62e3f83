"""Central finite-difference checks of perception gradients (shared by the model tests).

Usage in a test::

    from tests.planner.perception.gradcheck import check_gradients
    check_gradients(model, p, n, q, m)          # asserts, returns the worst errors

``model.evaluate(p, n, q, m, **kw) -> (per (N,K), dper_dp (N,K,3), dper_dn (N,K,3))`` is
compared with central differences of ``model.value(p, n, q, m, **kw)`` (or of
``evaluate(...)[0]`` with ``use_value=False``) where each of the 3 coordinates of every
p_i and n_i is moved by ``+-h`` in turn (n is NOT renormalised: the models return the
Euclidean gradient). One perturbation of agent i changes only row i, so the whole check
costs 12 value calls for any N and K.

Pairs whose value changes non-smoothly inside the stencil (on a kink of ``max(0, .)``,
say) are excluded with ``mask: (N, K) bool`` (True = check this pair); :func:`smooth_mask`
builds such a mask by comparing the central difference with both one-sided ones.
"""

from __future__ import annotations

import numpy as np

__all__ = ["numeric_gradients", "smooth_mask", "check_gradients"]


def _value_fn(model, use_value: bool, kwargs: dict):
    if use_value:
        return lambda p, n, q, m: model.value(p, n, q, m, **kwargs)
    return lambda p, n, q, m: model.evaluate(p, n, q, m, **kwargs)[0]


def numeric_gradients(model, p, n, q, m, *, h: float = 1e-6, use_value: bool = True, one_sided: bool = False, **kwargs):
    """Finite-difference gradients ``(dper_dp (N,K,3), dper_dn (N,K,3))``.

    With ``one_sided=True`` returns ``((fwd_p, bwd_p), (fwd_n, bwd_n))`` instead: the
    forward and backward differences, for kink detection.
    """
    value = _value_fn(model, use_value, kwargs)
    p = np.asarray(p, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    base = value(p, n, q, m)
    out = []
    for which in ("p", "n"):
        fwd = np.zeros(base.shape + (3,))
        bwd = np.zeros(base.shape + (3,))
        for c in range(3):
            e = np.zeros(3)
            e[c] = h
            if which == "p":
                plus, minus = value(p + e, n, q, m), value(p - e, n, q, m)
            else:
                plus, minus = value(p, n + e, q, m), value(p, n - e, q, m)
            fwd[..., c] = (plus - base) / h
            bwd[..., c] = (base - minus) / h
        out.append((fwd, bwd) if one_sided else 0.5 * (fwd + bwd))
    return tuple(out)


def smooth_mask(model, p, n, q, m, *, h: float = 1e-6, rtol: float = 1e-3, atol: float = 1e-5, **kwargs) -> np.ndarray:
    """``(N, K) bool``: pairs whose forward and backward differences agree in every
    coordinate of p and n (no kink within ``h``)."""
    (fp, bp), (fn, bn) = numeric_gradients(model, p, n, q, m, h=h, one_sided=True, **kwargs)
    ok_p = np.all(np.abs(fp - bp) <= atol + rtol * np.abs(fp), axis=-1)
    ok_n = np.all(np.abs(fn - bn) <= atol + rtol * np.abs(fn), axis=-1)
    return ok_p & ok_n


def check_gradients(
    model,
    p,
    n,
    q,
    m,
    *,
    mask=None,
    h: float = 1e-6,
    rtol: float = 1e-4,
    atol: float = 1e-6,
    min_checked: int = 1,
    use_value: bool = True,
    **kwargs,
):
    """Assert that ``model.evaluate``'s gradients match central differences.

    ``mask: (N, K) bool`` selects the pairs to check (default: all); at least
    ``min_checked`` of them must have a non-zero perception, so a test cannot pass by
    checking only zeros. Returns ``(worst_p_error, worst_n_error)`` (absolute).
    """
    per, gp, gn = model.evaluate(p, n, q, m, **kwargs)
    num_p, num_n = numeric_gradients(model, p, n, q, m, h=h, use_value=use_value, **kwargs)
    if mask is None:
        mask = np.ones(per.shape, dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    n_nonzero = int(np.count_nonzero(mask & (per != 0)))
    assert n_nonzero >= min_checked, f"only {n_nonzero} checked pairs have non-zero perception"
    errs = []
    for label, analytic, numeric in (("dper_dp", gp, num_p), ("dper_dn", gn, num_n)):
        a, b = analytic[mask], numeric[mask]
        bad = np.abs(a - b) > atol + rtol * np.abs(b)
        if bad.any():
            i = np.argwhere(bad)[0][0]
            raise AssertionError(
                f"{label}: analytic {a[i]} vs numeric {b[i]} ({int(bad.any(axis=-1).sum())} of {len(a)} pairs differ)"
            )
        errs.append(float(np.abs(a - b).max()) if len(a) else 0.0)
    return tuple(errs)

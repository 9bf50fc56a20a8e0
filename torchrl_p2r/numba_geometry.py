"""Compiled CPU kernels for geometry.py's two fused pieces: the Möbius layer after its matmul and the gyromidpoint.

On CPU the torch versions in geometry.py spend their time dispatching ~100 ops on [rows, 1] tensors per layer
(forward + backward), not computing: for small batches that made the hyperbolic encoder ~4x the cost of a
Euclidean MLP. Here a layer is a few compiled passes over its rows: the rows' reductions, their scalar math in
float64 (the backward's per-row coefficients included), and the output; the backward is one pass. The torch
versions stay for other devices and as the reference the tests compare with.

Möbius layer (see geometry._MobiusLayer for the algebra): with r = √c‖v‖ (at least 1e-15), p = 2c⟨v,b⟩,
q = c‖b‖², y = min(tanh r, m), a = y/r, the output is ``α v + β b``,

    α = (1 + a p + q) a K,   β = (1 - y²) K,   K = F(ζ) / D,   D = 1 + a p + y² q,   ζ² = (y² + a p + q) / D,

ζ = √c‖exp_0(v) ⊕ b‖ before the projection, F = the projection's shrink m/max(ζ, m), times artanh(ζ')/ζ' at the
projected radius ζ' for the tangent output. The backward needs only ∂(α, β)/∂(r, p, q): with
ψ = (d ln F/dζ)/(2ζ), λ = ψ/D and μ = (1 + ψ ζ²)/D, d ln K = λ dN - μ dD for N = y² + a p + q, which gives the
seven per-row coefficients below (α_r, α_p, ... folded with dr/dv = c v / r and dp/dv = 2c b).
Sums over a row may be reordered (vectorised); per-row math runs in float64 whatever the input's dtype.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_TINY = 1e-15
# rows of the per-row coefficient array coef [N_COEF, rows]
ALPHA, BETA, RHO, PI, U1, U2, U3, KA, SIGMA = range(9)
N_COEF = 9


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc"})
def _layer_sums(v, b, c, r, p, q):
    """Per row: r = max(√c‖v‖, 1e-15), p = 2c⟨v,b⟩, q = c‖b‖² (sums in the input's precision, reassociated)."""
    zero = v.dtype.type(0)
    sqrt_c = math.sqrt(c)
    for i in range(v.shape[0]):
        bi = 0 if b.shape[0] == 1 else i
        vv, vb, bb = zero, zero, zero
        for j in range(v.shape[1]):
            vv += v[i, j] * v[i, j]
            vb += v[i, j] * b[bi, j]
            bb += b[bi, j] * b[bi, j]
        if math.isfinite(vv) and math.isfinite(vb):
            norm, vb64 = math.sqrt(float(vv)), float(vb)
        else:
            norm, vb64 = _row_sums_scaled(v, b, i, bi)
        r[i] = max(sqrt_c * norm, _TINY)
        p[i], q[i] = 2.0 * c * vb64, c * float(bb)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _row_sums_scaled(v, b, i, bi):
    """‖v_i‖ and ⟨v_i, b_bi⟩ in float64 after scaling by max|v_i|, for rows whose ‖v_i‖² overflows."""
    scale = 0.0
    for j in range(v.shape[1]):
        scale = max(scale, abs(float(v[i, j])))
    vv, vb = 0.0, 0.0
    for j in range(v.shape[1]):
        s = float(v[i, j]) / scale
        vv += s * s
        vb += s * float(b[bi, j])
    return scale * math.sqrt(vv), scale * vb


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _layer_chain(r, p, q, t, m):
    """The row's algebra from r = √c‖v‖, p = 2c⟨v,b⟩, q = c‖b‖² and t = tanh r (no calls: vectorisable)."""
    y = min(t, m)
    a = y / r
    e2 = a * p
    y2 = y * y
    one_e2 = 1.0 + e2
    inv_den = 1.0 / max(one_e2 + y2 * q, _TINY)
    zeta2 = max(y2 + e2 + q, 0.0) * inv_den
    zeta = math.sqrt(zeta2)
    return y, a, e2, y2, one_e2 + q, inv_den, zeta2, zeta, m / max(zeta, m), min(max(zeta, _TINY), m)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def layer_forward(v, b, c, m, tangent, relu, slope, need_grad, out, coef):
    """``out = α v + β b`` row by row (when ``relu``, a leaky ReLU: ``slope·o`` for ``o <= 0``, 0 at ``slope`` 0);
    ``b`` has 1 row (shared) or one per row of ``v``.

    ``coef`` [N_COEF or 2, rows] receives α, β (and, when ``need_grad``, the backward's coefficients). The rows'
    scalar math runs in passes over all rows (reductions, tanh, artanh, algebra), so that the algebra vectorises.
    """
    n = v.shape[0]
    r, p, q, t, log_factor = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.ones(n)
    _layer_sums(v, b, c, r, p, q)
    for i in range(n):
        t[i] = math.tanh(r[i])
    if tangent:  # the log factor artanh(ζ')/ζ' at the projected radius ζ'
        for i in range(n):
            zs = _layer_chain(r[i], p[i], q[i], t[i], m)[9]
            log_factor[i] = math.atanh(zs) / zs
    for i in range(n):
        ri, pi, qi, ti, lf = r[i], p[i], q[i], t[i], log_factor[i]
        y, a, e2, y2, a1, inv_den, zeta2, zeta, shrink, zs = _layer_chain(ri, pi, qi, ti, m)
        k = lf * shrink * inv_den
        one_y2 = 1.0 - y2
        coef[ALPHA, i] = a1 * a * k
        coef[BETA, i] = one_y2 * k
        if need_grad:
            y_r = one_y2 if ti <= m else 0.0  # dy/dr: 1 - tanh² below the cap, 0 on it
            a_r = (y_r - a) / ri
            zs2 = zs * zs
            # ψ = (d ln F/dζ)/(2ζ): F = m/ζ when projected, artanh(ζ)/ζ (tangent) or 1 below the radius
            psi_log = 0.5 * (1.0 / (1.0 - zs2) - lf) / (zs2 * lf) if tangent else 0.0
            psi = -0.5 / zeta2 if zeta >= m else psi_log
            lam = psi * inv_den
            mu = (1.0 + psi * zeta2) * inv_den
            kappa = lam - mu
            r_fac = c / ri  # dr/dv = c v / r
            yy = y * y_r
            coef[RHO, i] = (kappa * pi * a_r + 2.0 * (lam - mu * qi) * yy) * r_fac
            coef[PI, i] = kappa * a
            coef[U1, i] = (a1 + e2) * a_r * k * r_fac
            coef[U2, i] = k * yy * r_fac
            coef[U3, i] = k * a * a
            coef[KA, i] = k * a
            coef[SIGMA, i] = lam - mu * y2
    dtype = v.dtype.type
    zero, neg = dtype(0), dtype(slope)
    leaky = relu and slope != 0.0
    for i in range(n):
        bi = 0 if b.shape[0] == 1 else i
        alpha, beta = dtype(coef[ALPHA, i]), dtype(coef[BETA, i])
        for j in range(v.shape[1]):
            o = alpha * v[i, j] + beta * b[bi, j]
            if relu and o <= 0:  # a NaN stays NaN
                o = neg * o if leaky else zero
            out[i, j] = o


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc"})
def layer_backward(g, v, b, out, coef, c, relu, slope, need_v, need_b, g_v, g_b):
    """Gradients of :func:`layer_forward`: ``g_v`` per row; ``g_b`` per row, or summed into its single row.
    (Sums and the gradient's linear combinations may be reassociated.)"""
    dtype = v.dtype.type
    zero, neg = dtype(0), dtype(slope)  # neg: the leaky ReLU's gradient where its output is <= 0
    leaky = relu and slope != 0.0
    two_c = 2.0 * c
    acc = np.zeros(g_b.shape, dtype=np.float64)
    for i in range(v.shape[0]):
        bi = 0 if b.shape[0] == 1 else i
        ga, gb = zero, zero
        for j in range(v.shape[1]):
            gj = g[i, j] if not relu or out[i, j] > 0 else (neg * g[i, j] if leaky else zero)
            ga += gj * v[i, j]
            gb += gj * b[bi, j]
        ga, gb = float(ga), float(gb)
        h = ga * coef[ALPHA, i] + gb * coef[BETA, i]  # ⟨g, out⟩
        g_r = h * coef[RHO, i] + ga * coef[U1, i] - 2.0 * gb * coef[U2, i]
        g_p = two_c * (h * coef[PI, i] + ga * coef[U3, i])
        if need_v:
            alpha, gr, gp = dtype(coef[ALPHA, i]), dtype(g_r), dtype(g_p)
            for j in range(v.shape[1]):
                gj = g[i, j] if not relu or out[i, j] > 0 else (neg * g[i, j] if leaky else zero)
                g_v[i, j] = gj * alpha + gr * v[i, j] + gp * b[bi, j]
        if need_b:
            g_q = two_c * (h * coef[SIGMA, i] + ga * coef[KA, i])
            beta = coef[BETA, i]
            for j in range(v.shape[1]):
                gj = float(g[i, j]) if not relu or out[i, j] > 0 else (slope * float(g[i, j]) if leaky else 0.0)
                acc[bi, j] += gj * beta + g_p * float(v[i, j]) + g_q * float(b[bi, j])
    if need_b:
        for k in range(g_b.shape[0]):
            for j in range(g_b.shape[1]):
                g_b[k, j] = acc[k, j]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _midpoint_terms(x, w, k, c, m, lam, wl, y):
    """Fills λ_i, w_i λ_i and y = Σ w_i λ_i x_i / max(Σ w_i (λ_i - 1), 1e-10) of set ``k``; returns the scalars."""
    n, d = x.shape[1], x.shape[2]
    y[:] = 0.0
    mid_den = 0.0
    for i in range(n):
        s = 0.0
        for j in range(d):
            s += float(x[k, i, j]) * float(x[k, i, j])
        lam_den = 1.0 - c * s
        lam[i] = 2.0 / max(lam_den, _TINY)
        wl[i] = float(w[k, i]) * lam[i]
        mid_den += wl[i] - float(w[k, i])
        for j in range(d):
            y[j] += wl[i] * float(x[k, i, j])
    mid_den_c = max(mid_den, 1e-10)
    cy2 = 0.0
    for j in range(d):
        y[j] /= mid_den_c
        cy2 += y[j] * y[j]
    cy2 *= c
    root_arg = 1.0 - cy2
    root = math.sqrt(max(root_arg, _TINY))
    half = 1.0 / (1.0 + root)  # ½ ⊗ y = y / (1 + √(1 - c‖y‖²))
    cy2_c = max(cy2, 1e-30)
    cap = m / math.sqrt(cy2_c)  # geoopt's projection radius
    return mid_den, mid_den_c, cy2, cy2_c, root_arg, root, half, cap


@numba.njit(cache=True, nogil=True, error_model="numpy")
def midpoint_forward(x, w, c, m, out):
    n, d = x.shape[1], x.shape[2]
    lam, wl, y = np.empty(n), np.empty(n), np.empty(d)
    for k in range(x.shape[0]):
        _, _, _, _, _, _, half, cap = _midpoint_terms(x, w, k, c, m, lam, wl, y)
        factor = min(half, cap)
        for j in range(d):
            out[k, j] = y[j] * factor


@numba.njit(cache=True, nogil=True, error_model="numpy")
def midpoint_backward(g, x, w, c, m, need_w, g_x, g_w):
    """Gradients of :func:`midpoint_forward` (``min(half, cap)`` passes the gradient to ``half`` on a tie)."""
    n, d = x.shape[1], x.shape[2]
    lam, wl, y, g_num = np.empty(n), np.empty(n), np.empty(d), np.empty(d)
    for k in range(x.shape[0]):
        mid_den, mid_den_c, cy2, cy2_c, root_arg, root, half, cap = _midpoint_terms(x, w, k, c, m, lam, wl, y)
        take_half = half <= cap
        factor = half if take_half else cap
        g_factor = 0.0
        for j in range(d):
            g_factor += float(g[k, j]) * y[j]
        g_cy2 = 0.0
        if take_half:
            if root_arg >= _TINY:  # half = 1/(1 + √(1 - cy2))
                g_cy2 = 0.5 * g_factor * half * half / root
        elif cy2 >= 1e-30:  # cap = m / √cy2
            g_cy2 = -0.5 * g_factor * cap / cy2_c
        g_mid_den = 0.0
        for j in range(d):
            g_num[j] = (float(g[k, j]) * factor + 2.0 * c * g_cy2 * y[j]) / mid_den_c
            g_mid_den -= g_num[j] * y[j]
        if mid_den < 1e-10:
            g_mid_den = 0.0
        for i in range(n):
            g_wl = g_mid_den
            s = 0.0
            for j in range(d):
                xij = float(x[k, i, j])
                g_wl += g_num[j] * xij
                s += xij * xij
            if need_w:
                g_w[k, i] = g_wl * lam[i] - g_mid_den
            # λ = 2 / max(1 - c‖x‖², 1e-15): dλ/d‖x‖² = c λ²/2 where unclamped
            g_s = 0.5 * c * g_wl * float(w[k, i]) * lam[i] * lam[i] if 1.0 - c * s >= _TINY else 0.0
            for j in range(d):
                g_x[k, i, j] = g_num[j] * wl[i] + 2.0 * g_s * float(x[k, i, j])

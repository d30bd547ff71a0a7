"""Component-wise vector helpers for the vectorised closed-form IK.

A vector over a batch is a tuple ``(x, y, z)`` of 1-D arrays (contiguous per component,
which is what numpy's element-wise loops run fastest on). A *constant* vector is a length-3
numpy array of floats; products with its zero (or +-1) entries are skipped, so a model whose
axes are coordinate axes (most URDFs) pays only for the terms that are not zero.
"""

from __future__ import annotations

import numpy as np


def _scaled(k: float, a):
    if k == 1.0:
        return a
    if k == -1.0:
        return -a
    return k * a


def lin(terms, const: float = 0.0):
    """``const + sum(k * a for k, a in terms)``, skipping ``k == 0``; returns a float if all vanish."""
    out = None
    for k, a in terms:
        k = float(k)
        if k == 0.0:
            continue
        if out is None:
            out = _scaled(k, a)
        elif k == 1.0:
            out = out + a
        elif k == -1.0:
            out = out - a
        else:
            out = out + k * a
    if out is None:
        return const
    return out + const if const != 0.0 else out


def dot(k: np.ndarray, v) -> np.ndarray:
    """``k . v`` for a constant ``k (3,)`` and a batch vector ``v``."""
    return lin(zip(k, v))


def axis_aligned(k: np.ndarray):
    """``(j, sign)`` if ``k`` is ``+-e_j`` exactly, else None."""
    nz = np.flatnonzero(k)
    if len(nz) == 1 and abs(abs(k[nz[0]]) - 1.0) < 1e-15:
        return int(nz[0]), float(np.sign(k[nz[0]]))
    return None


def rotate(k: np.ndarray, c, s, v, inverse: bool = False):
    """Rodrigues: rotate batch vector ``v`` about the constant unit axis ``k`` by the angle
    with cosine ``c`` and sine ``s`` (arrays); ``inverse`` rotates by minus that angle."""
    al = axis_aligned(k)
    if al is not None:
        j, sign = al
        if inverse:
            sign = -sign
        j1, j2 = (j + 1) % 3, (j + 2) % 3
        out = [None, None, None]
        out[j] = v[j]
        if sign > 0:
            out[j1] = c * v[j1] - s * v[j2]
            out[j2] = s * v[j1] + c * v[j2]
        else:
            out[j1] = c * v[j1] + s * v[j2]
            out[j2] = c * v[j2] - s * v[j1]
        return tuple(out)
    kv = dot(k, v)
    kx = (lin([(k[1], v[2]), (-k[2], v[1])]), lin([(k[2], v[0]), (-k[0], v[2])]), lin([(k[0], v[1]), (-k[1], v[0])]))
    t = kv - c * kv
    out = []
    for i in range(3):
        o = c * v[i]
        o = o - s * kx[i] if inverse else o + s * kx[i]
        if k[i] != 0.0:
            o = o + _scaled(float(k[i]), t)
        out.append(o)
    return tuple(out)


def take(v, idx):
    """Gather a batch vector at indices."""
    return tuple(a[idx] if isinstance(a, np.ndarray) and a.ndim else a for a in v)


def norm2(v):
    return v[0] * v[0] + v[1] * v[1] + v[2] * v[2]


def perp2(k: np.ndarray, v, kv):
    """``|v - (k.v) k|^2`` for a constant unit ``k``, summed component-wise (no cancellation
    of ``|v|^2 - (k.v)^2``, which loses half the digits near the axis)."""
    out = None
    for i in range(3):
        r = v[i] if k[i] == 0.0 else v[i] - _scaled(float(k[i]), kv)
        out = r * r if out is None else out + r * r
    return out

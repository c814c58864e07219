"""First-order uncertainty of the seed methods' chains (docs/uncertainty.md).

Every uncertain quantity is carried as a :class:`Linear`: its value and its sensitivity to a
set of named, independent, standard-normal error sources (a shot's three readings, a station's
level reading, an upstream field). A step of a chain is linearised (GUM, JCGM 100 sec.
5.1.2: the first-order Taylor series) by its Jacobian in closed form (the best fit:
fieldcal.core.fit_sensitivity; the level frame: fieldcal.core.frames) and the sensitivities
are pushed through it, so correlations between points that share a source (the same level,
the same best fit, the same field) are kept exactly to first order. ``propagate`` linearises
any other function by central differences (fieldcal.core.chains_fd: the reference the
closed forms are tested against).

Sources:
- a shot (one reading of Hz, V, D, independent errors per reading, sigmas from the
  instrument model at that range and zenith angle);
- a level reading (two tilt errors perpendicular to up, each ``sigma_level_rad``);
- a published field (its full covariance, factored).

Building blocks (each the very function a procedure step evaluates): the frame from a level
and TB1/TB2 (fieldcal.core.frames), a best fit (fieldcal.core.bestfit), the mean of rounds.
Lengths mm, angles rad.
"""

from __future__ import annotations

import base64
from collections import OrderedDict
from contextlib import contextmanager
from functools import lru_cache
from typing import Callable, Mapping, Sequence

import numpy as np

from fieldcal.core.bestfit import fit
from fieldcal.core.fit_sensitivity import pose_jacobian, skew
from fieldcal.core.frames import frame_points_jacobian
from fieldcal.errors import GeometryError, InputError

# Relative central-difference step; an absolute floor for values near zero (unit vectors).
_REL_STEP = 1e-7
_ABS_STEP = 1e-7


class _Layout:
    """The sources of a quantity in order, with their widths: the column layout of ``sens``.

    Shared, unchanged, by every part of a quantity, so parts of it stack again without
    looking at their sources one by one.
    """

    __slots__ = ("keys", "widths", "wl", "offsets", "index", "size")

    def __init__(self, keys, widths):
        self.keys = tuple(keys)
        self.wl = tuple(int(w) for w in widths)  # the widths as ints (merging reads them one by one)
        self.widths = np.array(self.wl, dtype=np.intp)
        self.offsets = np.zeros(len(self.wl) + 1, dtype=np.intp)
        np.cumsum(self.widths, out=self.offsets[1:])
        self.index = {k: i for i, k in enumerate(self.keys)}
        self.size = int(self.offsets[-1])

    @classmethod
    def single(cls, key: str, width: int) -> _Layout:
        """The layout of one source (a shot): built without the general bookkeeping."""
        lay = cls.__new__(cls)
        lay.keys, lay.index, lay.size, lay.wl = (key,), {key: 0}, width, (int(width),)
        lay.widths, lay.offsets = np.array([width], dtype=np.intp), np.array([0, width], dtype=np.intp)
        return lay

    def columns_in(self, other: _Layout) -> np.ndarray:
        """Where each of this layout's columns lies in ``other`` (which holds all its keys)."""
        if other is self:
            return np.arange(self.size)
        if not self.keys:
            return np.zeros(0, dtype=np.intp)
        starts = other.offsets[[other.index[k] for k in self.keys]]
        return np.repeat(starts - self.offsets[:-1], self.widths) + np.arange(self.size)


def _merged(layouts: Sequence[_Layout]) -> _Layout:
    """The layout of quantities combined: their sources in order of first appearance."""
    first = layouts[0]
    distinct, ids = [first], {id(first)}
    for lay in layouts[1:]:
        if id(lay) not in ids:
            ids.add(id(lay))
            distinct.append(lay)
    return first if len(distinct) == 1 else _merged_distinct(tuple(distinct))


@lru_cache(maxsize=256)
def _merged_distinct(layouts: tuple[_Layout, ...]) -> _Layout:
    # layouts hash by identity: a combination met again (each check point of a field against
    # the same other field) is merged once; set arithmetic finds the new sources
    keys, widths = list(layouts[0].keys), list(layouts[0].wl)
    seen = set(keys)
    for lay in layouts[1:]:
        if seen.isdisjoint(lay.keys):  # all new (a shot's, a level's own source)
            keys.extend(lay.keys)
            widths.extend(lay.wl)
            seen.update(lay.keys)
            continue
        if seen.issuperset(lay.keys):
            continue
        for k, w in zip(lay.keys, lay.wl):
            if k not in seen:
                seen.add(k)
                keys.append(k)
                widths.append(w)
    if len(keys) == len(layouts[0].keys):
        return layouts[0]
    return _Layout(keys, widths)


class Linear:
    """A vector quantity to first order: ``value + sum_s sens[s] @ z_s`` with ``z_s ~ N(0, I)``.

    value : (k,)
    sens  : source id -> (k, m_s) sensitivity to that source's standard-normal errors

    Held packed: one (k, c) matrix over the c columns of the sources that are not zero for
    this quantity (a part of a field keeps the layout of all the field's sources, and only
    its own non-zero columns), so the algebra below is a few array operations whatever the
    number of sources. ``sens`` unpacks it, every source of the layout in order.
    """

    __slots__ = ("value", "_layout", "_cols", "_S", "_sens", "_via", "_memo")

    def __init__(self, value, sens: Mapping[str, np.ndarray] | None = None):
        v = np.asarray(value, dtype=float).reshape(-1)
        if sens is not None and len(sens) == 1:  # one source (a shot, a level): no stacking
            ((key, m),) = sens.items()
            m = np.array(m, dtype=float)
            if m.ndim != 2 or m.shape[0] != len(v):
                m = m.reshape(len(v), -1)
            self._set(v, _Layout((key,), (m.shape[1],)), np.arange(m.shape[1]), m)
            return
        mats = []
        for m in (sens or {}).values():
            m = np.asarray(m, dtype=float)
            if m.ndim != 2 or m.shape[0] != len(v):
                m = m.reshape(len(v), -1)
            mats.append(m)
        layout = _Layout(list((sens or {}).keys()), [m.shape[1] for m in mats])
        S = np.hstack(mats) if mats else np.zeros((len(v), 0))
        self._set(v, layout, np.arange(layout.size), S)

    def _set(self, v, layout, cols, S, via=()):
        self.value, self._layout, self._cols, self._S, self._sens = v, layout, cols, S, None
        self._via, self._memo = via, None

    @classmethod
    def _packed(cls, value, layout: _Layout, cols: np.ndarray, S: np.ndarray) -> Linear:
        q = cls.__new__(cls)
        q._set(np.asarray(value, dtype=float).reshape(-1), layout, cols, S)
        return q

    @property
    def factored(self) -> bool:
        """True when part of the sensitivities is held through shared nodes (``via``)."""
        return bool(self._via)

    @property
    def sens(self) -> dict[str, np.ndarray]:
        if self._via:
            return _expanded(self).sens
        if self._sens is None:
            lay = self._layout
            full = np.zeros((len(self.value), lay.size))
            full[:, self._cols] = self._S
            self._sens = {k: full[:, lay.offsets[i]:lay.offsets[i + 1]] for i, k in enumerate(lay.keys)}
        return self._sens

    def nonzero_sens(self) -> dict[str, np.ndarray]:
        """``sens`` without the sources whose sensitivities are all zero (same order)."""
        if self._via:
            return _expanded(self).nonzero_sens()
        lay = self._layout
        nz = self._cols[np.any(self._S != 0.0, axis=0)]
        # (np.unique would import numpy.ma, about 30 ms of a fresh run: docs/startup-and-import.md)
        which = sorted(set((np.searchsorted(lay.offsets, nz, side="right") - 1).tolist()))
        if len(which) == len(lay.keys):
            return dict(self.sens)
        full = np.zeros((len(self.value), lay.size))
        full[:, self._cols] = self._S
        return {lay.keys[i]: full[:, lay.offsets[i]:lay.offsets[i + 1]] for i in which}

    def matrix(self) -> np.ndarray:
        """(k, c) the non-zero columns of the sensitivities (whatever their sources)."""
        return _expanded(self)._S

    def cov(self) -> np.ndarray:
        """(k, k) covariance, mm^2 (or the units of value squared)."""
        if self._via:
            return covariances([self])[0]
        return self._S @ self._S.T

    def sigma(self) -> np.ndarray:
        if self._via:
            return np.sqrt(np.clip(np.diag(self.cov()), 0.0, None))
        return np.sqrt(np.einsum("ij,ij->i", self._S, self._S))

    def part(self, rows) -> Linear:
        """The sub-vector ``value[rows]`` with its sensitivities."""
        idx = np.asarray(rows, dtype=int)
        own = _pruned(self.value[idx], self._layout, self._cols, self._S[idx])
        return _with_via(own, [(n, B[idx]) for n, B in self._via]) if self._via else own

    def linear_map(self, A: np.ndarray, value=None) -> Linear:
        """``A @ self`` (A (j, k)); the value ``A @ value`` unless given."""
        own = Linear._packed(A @ self.value if value is None else value, self._layout, self._cols, A @ self._S)
        return _with_via(own, [(n, A @ B) for n, B in self._via]) if self._via else own

    def local(self) -> Linear:
        """The quantity's own part (its sensitivities not held through nodes), plain."""
        return Linear._packed(self.value, self._layout, self._cols, self._S) if self._via else self

    def to_json(self) -> dict:
        return {"value": self.value.tolist(), "sens": {k: m.tolist() for k, m in self.sens.items()}}

    @classmethod
    def from_json(cls, d: dict) -> Linear:
        return cls(np.array(d["value"], dtype=float), {k: np.array(m, dtype=float) for k, m in d["sens"].items()})


def _pruned(value, layout, cols, S) -> Linear:
    """A packed quantity without its all-zero columns."""
    nz = np.flatnonzero(np.any(S != 0.0, axis=0))
    if len(nz) < S.shape[1]:
        cols, S = cols[nz], S[:, nz]
    return Linear._packed(value, layout, cols, S)


_COLUMNS: dict = {}  # (id(layout), id(merged layout)) -> (layout, merged, its columns there)
_COLUMNS_MAX = 8192


def _columns_in(lay: _Layout, other: _Layout) -> np.ndarray:
    """``lay.columns_in(other)``, kept per pair of layouts (a merged layout is met again and
    again: each point of a field against the same other field, each round of a step). The
    entry holds both layouts, so an id is never taken for another object's."""
    key = (id(lay), id(other))
    hit = _COLUMNS.get(key)
    if hit is not None and hit[0] is lay and hit[1] is other:
        return hit[2]
    cols = lay.columns_in(other)
    cols.flags.writeable = False
    if len(_COLUMNS) >= _COLUMNS_MAX:
        _COLUMNS.clear()
    _COLUMNS[key] = (lay, other, cols)
    return cols


def _aligned(parts: Sequence[Linear]) -> tuple[_Layout, np.ndarray, list[np.ndarray]]:
    """(merged layout, the union of the parts' columns in it, each part's positions in the union)."""
    layout = _merged([p._layout for p in parts])
    first = parts[0]
    if all(p._layout is layout and p._cols is first._cols for p in parts):
        pos = np.arange(len(first._cols))
        return layout, first._cols, [pos] * len(parts)
    maps = []
    for p in parts:
        lay = p._layout
        cm = p._cols if lay is layout else _columns_in(lay, layout)
        # a part's columns are a sorted subset of its layout's: all of them when as many
        maps.append(cm if lay is layout or len(p._cols) == lay.size else cm[p._cols])
    every = np.concatenate(maps) if len(maps) > 1 else maps[0]
    mask = np.zeros(layout.size, dtype=bool)
    mask[every] = True
    union = np.flatnonzero(mask)  # sorted, each column once
    where = np.empty(layout.size, dtype=np.intp)
    where[union] = np.arange(len(union))
    pos = where[every]
    ends = np.cumsum([len(m) for m in maps]).tolist()
    return layout, union, [pos[a:b] for a, b in zip([0, *ends[:-1]], ends)]


# --------------------------------------------------------------------------- factored form
#
# A quantity may hold part of its sensitivities through shared *nodes*: q = own + sum_n B_n eta_n,
# eta_n a plain Linear of a few rows (a best fit's pose, a level frame's inputs) expanded over
# the elementary sources, shared by every point that depends on it. A field of N points then
# carries N small own parts and a few nodes of O(N) columns, not N x N numbers (docs/
# uncertainty.md, "Factored form"). Every result is the same as the expanded (dense) one: the
# covariances are sums over the elementary sources either way; the nodes are never treated
# as independent sources, so two copies of one node (a field read back from the store) agree.

def _with_via(own: Linear, via) -> Linear:
    """``own`` plus ``sum B node`` (same nodes merged by identity); plain when via is empty."""
    q = Linear._packed(own.value, own._layout, own._cols, own._S)
    via = tuple(via)
    if len({id(n) for n, _ in via}) == len(via):  # the usual case: each node once
        q._via = via
        return q
    merged: dict[int, list] = {}
    for node, B in via:
        hit = merged.get(id(node))
        if hit is None:
            merged[id(node)] = [node, np.asarray(B, dtype=float)]
        else:
            hit[1] = hit[1] + B
    q._via = tuple((n, B) for n, B in merged.values())
    return q


def _disjoint(parts: Sequence[Linear]) -> tuple[_Layout, np.ndarray] | None:
    """(layout, packed columns) of plain parts side by side when no two share a source (the
    own parts of distinct points, of one point's rounds): their layouts concatenated, cheaper
    than merging; None when some source is shared."""
    keys = [k for p in parts for k in p._layout.keys]
    if len(set(keys)) != len(keys):
        return None
    layout = _Layout(keys, np.concatenate([p._layout.widths for p in parts]) if parts else [])
    base = np.cumsum([0] + [p._layout.size for p in parts[:-1]])
    return layout, np.concatenate([b + p._cols for b, p in zip(base, parts)]) if parts else np.zeros(0, np.intp)


def _plain_sum(value, parts: Sequence[Linear]) -> Linear:
    """The sum of plain quantities of one size, with the given value."""
    layout, union, pos = _aligned(parts)
    S = np.zeros((len(value), len(union)))
    for p, q in zip(parts, pos):
        S[:, q] += p._S
    return Linear._packed(value, layout, union, S)


def _expanded(q: Linear) -> Linear:
    """The plain (dense) form of a quantity: own + sum B node over the elementary sources."""
    if not q._via:
        return q
    memo = q._memo if q._memo is not None else {}
    q._memo = memo
    if "dense" not in memo:
        own = q.local()
        memo["dense"] = _plain_sum(q.value, [own] + [Linear._packed(q.value, n._layout, n._cols, B @ n._S)
                                                     for n, B in q._via])
    return memo["dense"]


def _positions(small: Linear, big: Linear) -> tuple[np.ndarray, np.ndarray]:
    """(columns of ``small._S``, columns of ``big._S``) that are the same source column."""
    memo = big._memo if big._memo is not None else {}
    big._memo = memo
    inv = memo.get("inv")
    if inv is None:
        inv = memo["inv"] = np.full(big._layout.size + 1, -1, dtype=np.intp)
        inv[big._cols] = np.arange(len(big._cols))
    maps = memo.setdefault("maps", {})
    hit = maps.get(id(small._layout))
    if hit is None or hit[0] is not small._layout:
        lay, blay = small._layout, big._layout
        cm = np.full(lay.size, blay.size, dtype=np.intp)  # blay.size: absent (inv says -1 there)
        for i, k in enumerate(lay.keys):
            j = blay.index.get(k)
            if j is not None:
                cm[lay.offsets[i]:lay.offsets[i + 1]] = blay.offsets[j] + np.arange(lay.widths[i])
        hit = maps[id(small._layout)] = (small._layout, cm)
    pos = inv[hit[1][small._cols]]
    keep = np.flatnonzero(pos >= 0)
    return keep, pos[keep]


def _cross_plain(a: Linear, b: Linear) -> np.ndarray:
    """cov(a, b) of plain quantities; a node (b) looked up by the columns of a (few)."""
    if not a._S.shape[1] or not b._S.shape[1]:
        return np.zeros((len(a.value), len(b.value)))
    ia, ib = _positions(a, b)
    return a._S[:, ia] @ b._S[:, ib].T


def _node_cross(m: Linear, n: Linear) -> np.ndarray:
    """cov(node m, node n), kept with m (nodes are few; each pair computed once)."""
    memo = m._memo if m._memo is not None else {}
    m._memo = memo
    cache = memo.setdefault("cross", {})
    hit = cache.get(id(n))
    if hit is None or hit[0] is not n:
        hit = cache[id(n)] = (n, cross_cov(m, n) if m is not n else m._S @ m._S.T)
    return hit[1]


def _factored_cross(a: Linear, b: Linear) -> np.ndarray:
    """cov(a, b) = cov(own a, own b) + own-node terms + node-node terms (docs/uncertainty.md)."""
    la, lb = a.local(), b.local()
    C = _plain_cross(la, lb)
    for n, B in b._via:
        C = C + _cross_plain(la, n) @ B.T
    for n, B in a._via:
        C = C + B @ _cross_plain(lb, n).T
        for m, Bm in b._via:
            C = C + B @ _node_cross(n, m) @ Bm.T
    return C


def covariances(qs: Sequence[Linear]) -> list[np.ndarray]:
    """Each quantity's own covariance (the per-point 3x3 of a field), factored ones together:
    their distinct nodes stacked once (D rows, covariance C, D x D), then per quantity
    own own^T + X B^T + B X^T + B C B^T, X its own part's covariance with the nodes. Linear
    in the quantities; array-wise over them when they have one size and their own parts share
    no source (the points of one field)."""
    nodes: dict[int, tuple[Linear, int]] = {}
    D = 0
    for q in qs:
        for nd, _ in q._via:
            if id(nd) not in nodes:
                nodes[id(nd)] = (nd, D)
                D += len(nd.value)
    if not nodes:
        return [q.cov() for q in qs]
    Z = stack([nd for nd, _ in nodes.values()])
    CZ = Z._S @ Z._S.T
    owns = [q.local() for q in qs]
    k = len(qs[0].value)
    side = _disjoint(owns) if all(len(q.value) == k for q in qs) else None
    if side is None:
        return [_covariance_one(q, own, nodes, D, Z, CZ) for q, own in zip(qs, owns)]
    n = len(qs)
    Bq = np.zeros((n, k, D))
    for i, q in enumerate(qs):
        for nd, B in q._via:
            o = nodes[id(nd)][1]
            Bq[i, :, o:o + len(nd.value)] += B
    widths = np.array([own._S.shape[1] for own in owns])
    Sc = np.hstack([own._S for own in owns]).T  # (columns, k): every own column, point by point
    point = np.repeat(np.arange(n), widths)
    OO = np.zeros((n, k, k))
    np.add.at(OO, point, Sc[:, :, None] * Sc[:, None, :])
    own_all = Linear._packed(np.zeros(k), side[0], side[1], Sc.T)
    ia, iz = _positions(own_all, Z)  # own columns that are node columns too (a fit point's shots)
    X = np.zeros((n, k, D))
    for c0 in range(0, len(ia), 4096):  # in chunks: (columns, k, D) products
        a, z = ia[c0:c0 + 4096], iz[c0:c0 + 4096]
        np.add.at(X, point[a], Sc[a][:, :, None] * Z._S[:, z].T[:, None, :])
    BX = np.einsum("nkd,nld->nkl", Bq, X)
    C = OO + BX + np.transpose(BX, (0, 2, 1)) + np.einsum("nkd,de,nle->nkl", Bq, CZ, Bq)
    return list(C)


def _covariance_one(q, own, nodes, D, Z, CZ) -> np.ndarray:
    C = own._S @ own._S.T
    if q._via:
        Bq = np.zeros((len(q.value), D))
        for nd, B in q._via:
            o = nodes[id(nd)][1]
            Bq[:, o:o + len(nd.value)] += B
        if own._S.shape[1]:
            ia, iz = _positions(own, Z)
            BX = Bq @ (own._S[:, ia] @ Z._S[:, iz].T).T
            C = C + BX + BX.T
        C = C + Bq @ CZ @ Bq.T
    return C


def exact(value) -> Linear:
    """A quantity without uncertainty (an assigned value)."""
    return Linear(np.asarray(value, dtype=float))


def stack(parts: Sequence[Linear]) -> Linear:
    """Concatenate quantities (their common sources stay shared)."""
    if not parts:
        return Linear(np.zeros(0))
    if any(p._via for p in parts):
        parts = [_expanded(p) for p in parts]  # the joint form: dense (docs/uncertainty.md, "Size")
    value = np.concatenate([p.value for p in parts])
    layout, union, pos = _aligned(parts)
    if all(q is pos[0] for q in pos):
        return Linear._packed(value, layout, union, np.vstack([p._S for p in parts]))
    S = np.zeros((len(value), len(union)))
    r = 0
    for p, q in zip(parts, pos):
        S[r:r + len(p.value), q] = p._S
        r += len(p.value)
    return Linear._packed(value, layout, union, S)


def difference(a: Linear, b: Linear) -> Linear:
    """a - b, their shared sources cancelling."""
    if a._via or b._via:
        return _with_via(difference(a.local(), b.local()), [*a._via, *((n, -B) for n, B in b._via)])
    layout, union, (qa, qb) = _aligned([a, b])
    S = np.zeros((len(a.value), len(union)))
    S[:, qa] = a._S
    S[:, qb] -= b._S
    return Linear._packed(a.value - b.value, layout, union, S)


def split(q: Linear, size: int = 3) -> list[Linear]:
    """A stacked quantity back into parts of ``size`` (points)."""
    n = len(q.value) // size
    if q._via:
        return [q.part(range(i * size, (i + 1) * size)) for i in range(n)]
    S = q._S.reshape(n, size, q._S.shape[1])
    nz = np.any(S != 0.0, axis=1)
    out = []
    for i in range(n):
        keep = np.flatnonzero(nz[i])
        if len(keep) == S.shape[2]:
            out.append(Linear._packed(q.value[i * size:(i + 1) * size], q._layout, q._cols, S[i]))
        else:
            out.append(Linear._packed(q.value[i * size:(i + 1) * size], q._layout, q._cols[keep], S[i][:, keep]))
    return out


def cross_cov(a: Linear, b: Linear) -> np.ndarray:
    """(ka, kb) covariance between two quantities through their shared sources."""
    if a._via or b._via:
        return _factored_cross(a, b)
    return _plain_cross(a, b)


def _plain_cross(a: Linear, b: Linear) -> np.ndarray:
    layout, union, (qa, qb) = _aligned([a, b])
    Sa = np.zeros((len(a.value), len(union)))
    Sb = np.zeros((len(b.value), len(union)))
    Sa[:, qa] = a._S
    Sb[:, qb] = b._S
    return Sa @ Sb.T


def jacobian(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of ``fn`` at ``x`` (k, n)."""
    x = np.asarray(x, dtype=float)
    y0 = np.asarray(fn(x), dtype=float).reshape(-1)
    J = np.empty((len(y0), len(x)))
    for j in range(len(x)):
        h = max(_ABS_STEP, _REL_STEP * abs(x[j]))
        xp = x.copy()
        xm = x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (np.asarray(fn(xp), dtype=float).reshape(-1) - np.asarray(fn(xm), dtype=float).reshape(-1)) / (2 * h)
    return J


def propagate(fn: Callable[[np.ndarray], np.ndarray], inp: Linear) -> Linear:
    """``fn(inp)`` to first order by central differences: value fn(x), sensitivities J @ sens
    (JCGM 100 eq. 13). The reference the closed forms below are tested against."""
    y = np.asarray(fn(inp.value), dtype=float).reshape(-1)
    inp = _expanded(inp)
    if not inp._S.shape[1]:
        return Linear._packed(y, inp._layout, inp._cols, np.zeros((len(y), inp._S.shape[1])))
    return inp.linear_map(jacobian(fn, inp.value), value=y)


def mean_of_rounds(per_round: Sequence[Sequence[Linear]]) -> list[Linear]:
    """Point by point, the mean over rounds of lists of points (the same points in each round)."""
    return [mean(list(q)) for q in zip(*per_round)]


def mean(parts: Sequence[Linear]) -> Linear:
    """The mean of equally-sized quantities (the mean of rounds): linear, exact."""
    n = len(parts)
    if n == 0:
        raise InputError("a mean needs at least one round")
    if any(p._via for p in parts):
        owns = [p.local() for p in parts]
        side = _disjoint(owns)
        if side is not None:  # each round its own shots: side by side
            own = Linear._packed(sum(p.value for p in parts) / n, side[0], side[1],
                                 np.hstack([p._S for p in owns]) / n)
        else:
            own = mean(owns)
        return _with_via(own, [(nd, B / n) for p in parts for nd, B in p._via])
    layout, union, pos = _aligned(parts)
    S = np.zeros((len(parts[0].value), len(union)))
    for p, q in zip(parts, pos):
        S[:, q] += p._S
    return Linear._packed(sum(p.value for p in parts) / n, layout, union, S / n)


# --------------------------------------------------------------------------- sources

def spherical_jacobian(p_station) -> np.ndarray:
    """(N, 3, 3): d(x, y, z)/d(Hz, V, D) at Cartesian points (station frame, mm).

    Hz counter-clockwise from +x, V the zenith angle (docs/uncertainty.md, docs/methods.md §2).
    """
    p = np.asarray(p_station, dtype=float).reshape(-1, 3)
    d = np.linalg.norm(p, axis=1)
    hz = np.arctan2(p[:, 1], p[:, 0])
    v = np.arccos(np.clip(p[:, 2] / np.where(d > 0, d, 1.0), -1.0, 1.0))
    sv, cv, sh, ch = np.sin(v), np.cos(v), np.sin(hz), np.cos(hz)
    J = np.empty((len(p), 3, 3))
    J[:, :, 0] = np.column_stack([-d * sv * sh, d * sv * ch, np.zeros_like(d)])
    J[:, :, 1] = np.column_stack([d * cv * ch, d * cv * sh, -d * sv])
    J[:, :, 2] = np.column_stack([sv * ch, sv * sh, cv])
    return J


def reading_sigmas(model, p_station) -> np.ndarray:
    """(N, 3) sigma_Hz (rad), sigma_V (rad), sigma_D (mm) of shots at these station points."""
    p = np.asarray(p_station, dtype=float).reshape(-1, 3)
    d = np.linalg.norm(p, axis=1)
    if np.any(d <= 0):
        raise GeometryError("a shot at the station's origin has no direction")
    v = np.arccos(np.clip(p[:, 2] / d, -1.0, 1.0))
    s_hz, s_v, s_d = model.sigmas(d, v)
    return np.column_stack([np.broadcast_to(s_hz, d.shape), np.broadcast_to(s_v, d.shape),
                            np.broadcast_to(s_d, d.shape)])


def shot_covariance(model, p_station) -> np.ndarray:
    """(N, 3, 3) mm^2: Cartesian covariance of single shots, J diag(sigma^2) J^T."""
    J = spherical_jacobian(p_station)
    s = reading_sigmas(model, p_station)
    Js = J * s[:, None, :]
    return Js @ np.transpose(Js, (0, 2, 1))


def shot(model, p_station, source: str) -> Linear:
    """One measured point (station frame) with its own reading errors as source ``source``."""
    p = np.asarray(p_station, dtype=float).reshape(3)
    J = spherical_jacobian(p)[0]
    s = reading_sigmas(model, p)[0]
    return Linear(p, {source: J * s[None, :]})


def level(model, up, source: str) -> Linear:
    """A level reading: unit up, two tilt errors perpendicular to it, each sigma_level_rad."""
    u = np.asarray(up, dtype=float).reshape(3)
    n = np.linalg.norm(u)
    if not np.isfinite(n) or n < 1e-12:
        raise GeometryError("the level (up vector) must be a finite non-zero 3-vector")
    u = u / n
    e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    s = float(model.sigma_level_rad)
    return Linear(u, {source: s * np.column_stack([e1, e2])} if s > 0 else {})


def from_covariance(value, cov, source: str) -> Linear:
    """A quantity with a known covariance (e.g. a published field) as one source."""
    value = np.asarray(value, dtype=float).reshape(-1)
    c = np.asarray(cov, dtype=float).reshape(len(value), len(value))
    c = (c + c.T) / 2
    w, V = np.linalg.eigh(c)
    if w.min(initial=0.0) < -1e-9 * max(w.max(initial=0.0), 1e-30):
        raise InputError(f"covariance of {source} is not positive semi-definite")
    w = np.clip(w, 0.0, None)
    keep = w > 1e-16 * max(w.max(initial=0.0), 1e-300)
    return Linear(value, {source: V[:, keep] * np.sqrt(w[keep])} if keep.any() else {})


# --------------------------------------------------------------------------- chain blocks

_DENSE_REFERENCE = [False]  # True inside dense_reference(): the blocks expand every sensitivity


@contextmanager
def dense_reference():
    """Within it the chain blocks build the expanded (dense) sensitivities, as before the
    factored form: the reference the factored results are tested against (its cost grows with
    the square of the points)."""
    old = _DENSE_REFERENCE[0]
    _DENSE_REFERENCE[0] = True
    try:
        yield
    finally:
        _DENSE_REFERENCE[0] = old


def _apply_jacobian(J: np.ndarray, parts: Sequence[Linear], value) -> Linear:
    """``J @ stack(parts)``, plain, without stacking: each part's own columns added in place and
    each node's share summed over the parts first (linear in the parts)."""
    owns = [p.local() for p in parts]
    side = _disjoint(owns)
    if side is not None:  # distinct points: their own parts side by side
        layout, union = side
        ks = np.cumsum([0] + [len(p.value) for p in parts])
        S = np.hstack([J[:, ks[i]:ks[i + 1]] @ own._S for i, own in enumerate(owns)])
        pos = None
    else:
        layout, union, pos = _aligned(owns)
        S = np.zeros((J.shape[0], len(union)))
    acc: dict[int, list] = {}
    r = 0
    for i, (p, own) in enumerate(zip(parts, owns)):
        k = len(p.value)
        Jk = J[:, r:r + k]
        if pos is not None and own._S.shape[1]:
            S[:, pos[i]] += Jk @ own._S
        for nd, B in p._via:
            hit = acc.get(id(nd))
            if hit is None:
                acc[id(nd)] = [nd, Jk @ B]
            else:
                hit[1] += Jk @ B
        r += k
    base = Linear._packed(value, layout, union, S)
    if not acc:
        return base
    return _plain_sum(value, [base] + [Linear._packed(value, nd._layout, nd._cols, M @ nd._S)
                                       for nd, M in acc.values()])


def _values(parts: Sequence[Linear]) -> np.ndarray:
    return np.array([q.value for q in parts], dtype=float).reshape(-1, 3)


def level_frame_points(up: Linear, tb1: Linear, tb2: Linear, points: Sequence[Linear], origin) -> list[Linear]:
    """Points in the assembly frame built from a level and TB1/TB2 (docs/methods.md §4), one round.

    Closed form (fieldcal.core.frames.frame_points_jacobian): each point's sensitivities are the
    frame's share, the same 9 inputs for all, and its own shot turned by R. Factored: the
    frame's inputs are one node shared by the points (docs/uncertainty.md, "Factored form").
    """
    n = len(points)
    if not _DENSE_REFERENCE[0]:
        frame = stack([_expanded(up), _expanded(tb1), _expanded(tb2)])  # the node (9, c)
        fx = frame.value
        p, Jf, R = frame_points_jacobian(fx[0:3], fx[3:6], fx[6:9], _values(points), np.asarray(origin, dtype=float))
        out = []
        for i, q in enumerate(points):
            own = q.local()
            loc = Linear._packed(p[i], own._layout, own._cols, R @ own._S)
            out.append(_with_via(loc, [(frame, Jf[i]), *((nd, R @ B) for nd, B in q._via)]))
        return out
    inp = stack([up, tb1, tb2, *points])
    x = inp.value
    p, Jf, R = frame_points_jacobian(x[0:3], x[3:6], x[6:9], x[9:].reshape(n, 3), np.asarray(origin, dtype=float))
    S = inp.matrix()
    out = np.einsum("nak,kc->nac", Jf, S[:9]) + np.einsum("ab,nbc->nac", R, S[9:].reshape(n, 3, S.shape[1]))
    return split(Linear._packed(p.reshape(-1), inp._layout, inp._cols, out.reshape(3 * n, S.shape[1])))


def _rotvec(R) -> np.ndarray:
    """Rotation vector (rad) of a rotation matrix: the SO(3) log map, for angles below pi.

    Used on R R0^T, a rotation within micro-radians of the identity, where it is exact to
    rounding; numpy only, so a run does not import scipy.spatial (about 0.3 s) for it.
    """
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin(a) axis
    s = float(np.linalg.norm(v))
    a = float(np.arctan2(s, 0.5 * (np.trace(R) - 1.0)))
    return v * (a / s) if s > 1e-300 else v


_FITS: OrderedDict = OrderedDict()  # a best fit's inputs (their bytes) -> (result, pose Jacobian)
_FITS_MAX = 128


_UNKEYED = object()


def _key_part(v):
    """A hashable, exact key of a fit argument (its bytes for an array), or _UNKEYED."""
    if v is None or isinstance(v, (str, int, float, bool)):
        return v
    if isinstance(v, np.ndarray):
        return (v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, (list, tuple)):
        parts = tuple(_key_part(x) for x in v)
        return _UNKEYED if any(x is _UNKEYED for x in parts) else parts
    return _UNKEYED


def _fit_jacobian(names, a, b, u, fit_kw):
    """(bestfit.fit of these inputs, its pose Jacobian (7, inputs)): the chain of one step asks
    for the same fit several times (a locate's targets, its residuals, its pose covariance and
    level check; a consistency method's points, its inside fit), so the answer is kept, keyed by
    the exact bytes of the inputs (the same inputs, the same bits; read-only Jacobian)."""
    key = (tuple(names), _key_part(a), _key_part(b), _key_part(u),
           tuple((k, _key_part(fit_kw[k])) for k in sorted(fit_kw)))
    if any(x is _UNKEYED for x in key[1:4]) or any(v is _UNKEYED for _, v in key[4]):
        key = None
    hit = _FITS.get(key) if key is not None else None
    if hit is not None:
        _FITS.move_to_end(key)
        return hit
    res = fit(list(names), a, b, up=u, **fit_kw)
    Jp = pose_jacobian(res, a, b, weights=fit_kw.get("weights"), up=u)
    Jp.flags.writeable = False
    if key is not None:
        _FITS[key] = (res, Jp)
        if len(_FITS) > _FITS_MAX:
            _FITS.popitem(last=False)
    return res, Jp


def fitted_points(measured: Sequence[Linear], nominal: Sequence[Linear], targets: Sequence[Linear],
                  names: Sequence[str], up: Linear | None = None, **fit_kw) -> tuple[list[Linear], Linear]:
    """Locate a station by best fit of ``measured`` onto ``nominal``, apply it to ``targets``.

    Returns (targets in the nominal frame, pose). The pose is (tx, ty, tz, wx, wy, wz): the
    translation (mm) and the rotation vector (rad) of R R0^T, R0 the fitted rotation, so its
    6x6 covariance is the fit's covariance with small rotations about the target frame's axes.
    ``fit_kw`` are passed to bestfit.fit (free, exclude, weights): the same estimator as the step.
    The fit's sensitivity is closed form (fieldcal.core.fit_sensitivity); the targets enter
    linearly (y = s R tg + t), with R = Exp(w) R0 at w = 0: dy = dt - [s R tg]x dw + R tg ds
    + s R dtg (docs/uncertainty.md). Factored: the pose (7 rows) is one node shared by the
    targets, each holding A_j and its own part (docs/uncertainty.md, "Factored form").
    """
    n, m = len(measured), len(targets)
    if not _DENSE_REFERENCE[0]:
        a, b = _values(measured), _values(nominal)
        u = up.value if up is not None else None
        res = fit(list(names), a, b, up=u, **fit_kw)
        T = res.transform
        Jp = pose_jacobian(res, a, b, weights=fit_kw.get("weights"), up=u)
        P = _apply_jacobian(Jp, [*measured, *nominal] + ([up] if up is not None else []), np.zeros(7))
        tg = _values(targets) if m else np.zeros((0, 3))
        Rtg = tg @ T.R.T
        A = np.zeros((m, 3, 7))
        A[:, :, 0:3] = np.eye(3)
        A[:, :, 3:6] = -skew(T.scale * Rtg)
        A[:, :, 6] = Rtg
        sR = T.scale * T.R
        Ttg = T.apply(tg) if m else tg
        out = []
        for j, q in enumerate(targets):
            own = q.local()
            loc = Linear._packed(Ttg[j], own._layout, own._cols, sR @ own._S)
            out.append(_with_via(loc, [(P, A[j]), *((nd, sR @ B) for nd, B in q._via)]))
        pose = _pruned(np.concatenate([T.t, np.zeros(3)]), P._layout, P._cols, P._S[:6])
        return out, pose
    parts = [*measured, *nominal, *targets] + ([up] if up is not None else [])
    inp = stack(parts)
    x, S = inp.value, inp.matrix()
    k_t = 6 * n  # first row of the targets in the stacked input
    a, b = x[:3 * n].reshape(n, 3), x[3 * n:k_t].reshape(n, 3)
    u = x[k_t + 3 * m:] if up is not None else None
    res, Jp = _fit_jacobian(names, a, b, u, fit_kw)  # Jp: (7, fit inputs)
    T = res.transform
    tg = x[k_t:k_t + 3 * m].reshape(m, 3)
    fit_rows = np.r_[0:k_t, k_t + 3 * m:len(x)]
    P = Jp @ S[fit_rows]  # the pose's sensitivities (7, c)
    Rtg = tg @ T.R.T
    A = np.zeros((m, 3, 7))
    A[:, :, 0:3] = np.eye(3)
    A[:, :, 3:6] = -skew(T.scale * Rtg)
    A[:, :, 6] = Rtg
    own = S[k_t:k_t + 3 * m].reshape(m, 3, S.shape[1])
    St = np.einsum("jap,pc->jac", A, P) + np.einsum("ab,jbc->jac", T.scale * T.R, own)
    value = np.concatenate([T.apply(tg).reshape(-1), T.t, np.zeros(3)])
    out = Linear._packed(value, inp._layout, inp._cols, np.vstack([St.reshape(3 * m, S.shape[1]), P[:6]]))
    k = 3 * m
    return split(out.part(range(k))) if m else [], out.part(range(k, k + 6))


def _fit_of(measured, nominal, names, up, fit_kw):
    """(stacked input, fit result, pose Jacobian, pose sensitivities (7, c)) of a best fit."""
    n = len(measured)
    inp = stack([*measured, *nominal] + ([up] if up is not None else []))
    x = inp.value
    a, b = x[:3 * n].reshape(n, 3), x[3 * n:6 * n].reshape(n, 3)
    u = x[6 * n:] if up is not None else None
    res, Jp = _fit_jacobian(names, a, b, u, fit_kw)
    return inp, res, Jp @ inp.matrix()


def fit_residuals(measured: Sequence[Linear], nominal: Sequence[Linear], names: Sequence[str],
                  up: Linear | None = None, **fit_kw) -> Linear:
    """The residuals e_i = T(a_i) - b_i of a best fit, every point (excluded ones too), stacked:
    de_i = dt - [s R a_i]x dw + R a_i ds + s R da_i - db_i, the pose's share closed form."""
    n = len(measured)
    inp, res, P = _fit_of(measured, nominal, names, up, fit_kw)
    T, S = res.transform, inp.matrix()
    a = inp.value[:3 * n].reshape(n, 3)
    Ra = a @ T.R.T
    A = np.zeros((n, 3, 7))
    A[:, :, 0:3] = np.eye(3)
    A[:, :, 3:6] = -skew(T.scale * Ra)
    A[:, :, 6] = Ra
    E = (np.einsum("jap,pc->jac", A, P) + np.einsum("ab,jbc->jac", T.scale * T.R, S[:3 * n].reshape(n, 3, S.shape[1]))
         - S[3 * n:6 * n].reshape(n, 3, S.shape[1]))
    return Linear._packed(res.residuals.reshape(-1).copy(), inp._layout, inp._cols, E.reshape(3 * n, S.shape[1]))


def fitted_direction(measured: Sequence[Linear], nominal: Sequence[Linear], direction: Linear,
                     names: Sequence[str], **fit_kw) -> Linear:
    """A direction of the station (normalised) turned into the nominal frame by the best fit of
    ``measured`` onto ``nominal``: q = R d / |d|, dq = -[q]x dw + R (I - dh dh^T) dd / |d|."""
    n = len(measured)
    if not _DENSE_REFERENCE[0]:
        a, b = _values(measured), _values(nominal)
        res = fit(list(names), a, b, **fit_kw)
        P = _apply_jacobian(pose_jacobian(res, a, b, weights=fit_kw.get("weights")), [*measured, *nominal],
                            np.zeros(7))
        dl = _expanded(direction)
        d = dl.value
        nd = float(np.linalg.norm(d))
        dh = d / nd
        R = res.transform.R
        q = R @ dh
        M = R @ ((np.eye(3) - np.outer(dh, dh)) / nd)
        return _plain_sum(q, [Linear._packed(q, P._layout, P._cols, -skew(q) @ P._S[3:6]),
                              Linear._packed(q, dl._layout, dl._cols, M @ dl._S)])
    inp = stack([*measured, *nominal, direction])
    x, S = inp.value, inp.matrix()
    a, b = x[:3 * n].reshape(n, 3), x[3 * n:6 * n].reshape(n, 3)
    res, Jp = _fit_jacobian(names, a, b, None, fit_kw)
    P = Jp @ S[:6 * n]
    d = x[6 * n:]
    nd = float(np.linalg.norm(d))
    dh = d / nd
    R = res.transform.R
    q = R @ dh
    Q = -skew(q) @ P[3:6] + R @ ((np.eye(3) - np.outer(dh, dh)) / nd) @ S[6 * n:]
    return Linear._packed(q, inp._layout, inp._cols, Q)


def pose_covariance(pose: Linear) -> np.ndarray:
    """(6, 6) covariance of a fitted pose (tx, ty, tz in mm; wx, wy, wz in rad)."""
    return pose.cov()


# --------------------------------------------------------------------------- whole chains

def measured_rounds(model, rounds: Sequence[Mapping[str, Sequence[float]]], names: Sequence[str],
                    prefix: str) -> list[dict[str, Linear]]:
    """Shots of each round as Linear quantities, one source per shot ``prefix/r{k}/{name}``."""
    out = []
    names = list(names)
    for k, r in enumerate(rounds, start=1):
        p = np.array([np.asarray(r[nm], dtype=float).reshape(3) for nm in names]).reshape(-1, 3)
        # all shots of a round at once: the same numbers as shot() one by one
        Js = spherical_jacobian(p) * reading_sigmas(model, p)[:, None, :]
        cols = np.arange(3)
        out.append({nm: Linear._packed(p[i], _Layout.single(f"{prefix}/r{k}/{nm}", 3), cols, Js[i])
                    for i, nm in enumerate(names)})
    return out


def field_points(points: Mapping[str, Sequence[float]], names: Sequence[str], cov, source: str) -> dict[str, Linear]:
    """Points of a published field with its (3n, 3n) covariance over ``names`` (in that order)."""
    names = list(names)
    val = np.concatenate([np.asarray(points[n], dtype=float) for n in names])
    q = from_covariance(val, cov, source)
    return dict(zip(names, split(q)))


def level_frame_field(up: Linear, rounds: Sequence[Mapping[str, Linear]], tb1: str, tb2: str,
                      names: Sequence[str], origin) -> dict[str, Linear]:
    """External field (and method 2): per round the level frame, then the mean of rounds."""
    per_round = [level_frame_points(up, r[tb1], r[tb2], [r[n] for n in names], origin) for r in rounds]
    return dict(zip(names, mean_of_rounds(per_round)))


def fitted_field(rounds: Sequence[Mapping[str, Linear]], nominal: Mapping[str, Linear], fit_names: Sequence[str],
                 names: Sequence[str], up: Linear | None = None, **fit_kw) -> tuple[dict[str, Linear], list[Linear]]:
    """Method 1 (and a consistency station): per round a best fit on ``fit_names`` of the
    field ``nominal``, the targets ``names`` transformed, then the mean. Returns (points, poses)."""
    per_round, poses = [], []
    for r in rounds:
        pts, pose = fitted_points([r[n] for n in fit_names], [nominal[n] for n in fit_names],
                                  [r[n] for n in names], fit_names, up=up, **fit_kw)
        per_round.append(pts)
        poses.append(pose)
    return dict(zip(names, mean_of_rounds(per_round))), poses


def two_station_field(up_b: Linear, rounds_a: Sequence[Mapping[str, Linear]], rounds_b: Sequence[Mapping[str, Linear]],
                      common: Sequence[str], tb1: str, tb2: str, names: Sequence[str], origin,
                      **fit_kw) -> dict[str, Linear]:
    """Method 3: per round A located in B on ``common``, TB1 carried into B, the level frame at
    B from up_b, TB1 (carried) and TB2, the points ``names`` of B transformed; then the mean."""
    per_round = []
    for ra, rb in zip(rounds_a, rounds_b):
        (tb1_b,), _ = fitted_points([ra[n] for n in common], [rb[n] for n in common], [ra[tb1]], common, **fit_kw)
        per_round.append(level_frame_points(up_b, tb1_b, rb[tb2], [rb[n] for n in names], origin))
    return dict(zip(names, mean_of_rounds(per_round)))


FIRST_ORDER_ENCODING = "float64 little-endian, base64"  # the matrices of field_to_json


def _b64(m) -> str:
    return base64.b64encode(np.ascontiguousarray(m, dtype="<f8").tobytes()).decode("ascii")


def _from_b64(text: str, rows: int) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype="<f8").reshape(rows, -1).astype(float)


def _packed_json(q: Linear) -> dict:
    """A plain quantity's non-zero sources: their keys, widths and one (k, sum widths) matrix."""
    nz = q.nonzero_sens()
    return {"keys": list(nz), "widths": [int(m.shape[1]) for m in nz.values()],
            "S": _b64(np.hstack(list(nz.values())) if nz else np.zeros((len(q.value), 0)))}


def _packed_from_json(d: dict, value) -> Linear:
    S = _from_b64(d["S"], len(value))
    offs = np.cumsum([0] + list(d["widths"]))
    return Linear(value, {k: S[:, offs[i]:offs[i + 1]] for i, k in enumerate(d["keys"])})


def field_to_json(points: Mapping[str, Linear]) -> dict:
    """A field's first-order form for storage, linear in the points: per point its own non-zero
    sensitivities (``sensitivities``: keys, widths, matrix), for factored points the matrices
    through the nodes (``via``: point -> node key -> B), each node once (``nodes``: key -> rows,
    keys, widths, matrix). Matrices as FIRST_ORDER_ENCODING: exact, and a few strings instead of
    a number each in the store's JSON."""
    sens, via, nodes, keys = {}, {}, {}, {}
    for name, q in points.items():
        sens[name] = _packed_json(q.local())
        if q._via:
            row = {}
            for nd, B in q._via:
                key = keys.get(id(nd))
                if key is None:
                    key = keys[id(nd)] = f"n{len(keys)}"
                    nodes[key] = {"rows": len(nd.value), **_packed_json(nd)}
                row[key] = _b64(B)
            via[name] = row
    return {"encoding": FIRST_ORDER_ENCODING, "sensitivities": sens, **({"via": via, "nodes": nodes} if via else {})}


def field_from_json(values: Mapping[str, Sequence[float]], stored: Mapping) -> dict[str, Linear]:
    """The points of a stored field (field_to_json's form, or the older one: per point source ->
    nested lists) as Linear quantities; each node is built once and shared by its points."""
    sens, via = stored.get("sensitivities") or {}, stored.get("via") or {}
    nodes = {k: _packed_from_json(v, np.zeros(int(v["rows"]))) for k, v in (stored.get("nodes") or {}).items()}
    out = {}
    for p in values:
        if p not in sens:
            continue
        value = np.asarray(values[p], dtype=float)
        d = sens[p]
        q = _packed_from_json(d, value) if "S" in d and "keys" in d else Linear(value, d)
        row = via.get(p)
        out[p] = _with_via(q, [(nodes[k], _from_b64(B, len(value))) for k, B in row.items()]) if row else q
    return out


def joint_covariance(points: Mapping[str, Linear], names: Sequence[str] | None = None) -> np.ndarray:
    """(3n, 3n) covariance of a field's points over ``names`` (default: all, in order)."""
    names = list(points) if names is None else list(names)
    return stack([points[n] for n in names]).cov()

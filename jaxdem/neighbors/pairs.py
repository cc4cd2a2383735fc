"""Candidate pairs from jax-md neighbor lists, and per-contact history that survives rebuilds.

Policy (see README, "Neighbor lists"):
* one jax-md OrderedSparse list (i < j) per pair interaction, cutoff = the largest possible
  R_i + R_j of the two groups and skin `dr_threshold`; the contact test itself is the real
  gap R_i + R_j - d > 0 inside the law;
* wet bridges reach beyond contact (to the rupture distance), but they only exist between
  pairs wetted once by `make_wet`: a rebuild merges the pairs whose bridge still holds
  (`keep`) into the new list, so a bridge never leaves the list before it ruptures, and
  the search cutoff stays the contact one (a rupture-range cutoff on a wide grading
  holds ~(2 + c_r)^3 / 8 times more candidates);
* inside a compiled chunk the list is fixed; each step first checks (for every member of a
  vmapped batch at once) that no body has moved more than skin/2 from where the list was
  built. When one has, the chunk stops *before* computing forces, the host rebuilds all
  lists, and the chunk goes on. No `lax.cond` rebuild inside vmap, never a missed contact;
* a rebuild that overflows the capacity is thrown away and the list reallocated (larger) on
  the host before any force is computed from it;
* history (shear force, moisture state) moves to the new slots by pair identity (i, j).
"""
from __future__ import annotations

import contextlib
import dataclasses
import warnings
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.contacts.geometry import PairHistory
from jaxdem.tree import pytree


def _jax_md_lists():
    """jax-md's `partition` and `space` modules. `import jax_md` runs its package __init__,
    which imports every module, and rigid_body builds shape constants with eager jax ops on
    import: 7-11 s on a 2-core CPU, for code we never call. Outside a session that has imported
    jax_md already, its package is stood in for while these two (and the util/dataclasses
    they import) load, then taken away, so a later `import jax_md` runs the real __init__
    and finds these modules loaded."""
    import sys
    if "jax_md.partition" in sys.modules:        # loaded, either way
        return sys.modules["jax_md.partition"], sys.modules["jax_md.space"]
    if "jax_md" in sys.modules:
        from jax_md import partition, space
        return partition, space
    import importlib.util
    import types
    spec = importlib.util.find_spec("jax_md")
    stand_in = types.ModuleType("jax_md")
    stand_in.__path__ = list(spec.submodule_search_locations)
    sys.modules["jax_md"] = stand_in
    try:
        from jax_md import partition, space
    finally:
        del sys.modules["jax_md"]
    return partition, space


@pytree
class PairList:
    """idx (2, P) int32 pairs (i, j) with i < j; empty slots hold N. history per slot."""
    idx: jax.Array
    history: PairHistory


@pytree
class BondList:
    """idx (2, B) int32 bonded pairs (static list, no neighbor search); state per bond."""
    idx: jax.Array
    state: object


def _lex_less(ai, aj, bi, bj):
    return (ai < bi) | ((ai == bi) & (aj < bj))


def remap_history(old: PairList, new_idx, n_bodies) -> PairList:
    """Carry history from `old` slots to `new_idx` slots with the same (i, j).

    Sort the old pairs once, then a vectorised binary search finds every new pair: static
    shapes, O(P log P), and no 64-bit keys (N^2 overflows int32 past 46k bodies)."""
    oi, oj = old.idx[0], old.idx[1]
    order = jnp.lexsort((oj, oi))
    si, sj = oi[order], oj[order]
    ni, nj = new_idx[0], new_idx[1]
    p_old = si.shape[0]
    lo = jnp.zeros(ni.shape, jnp.int32)
    hi = jnp.full(ni.shape, p_old, jnp.int32)
    steps = max(1, int(np.ceil(np.log2(p_old + 1))) + 1)

    def body(_, lh):
        lo, hi = lh
        mid = (lo + hi) // 2
        mc = jnp.clip(mid, 0, p_old - 1)
        less = _lex_less(si[mc], sj[mc], ni, nj) & (mid < hi)
        return jnp.where(less, mid + 1, lo), jnp.where(less, hi, mid)

    lo, _ = jax.lax.fori_loop(0, steps, body, (lo, hi))
    pos = jnp.clip(lo, 0, p_old - 1)
    found = (lo < p_old) & (si[pos] == ni) & (sj[pos] == nj) & (ni < n_bodies)
    src = order[pos]

    def take(h):
        g = h[src]
        mask = found.reshape(found.shape + (1,) * (g.ndim - 1))
        return jnp.where(mask, g, jnp.zeros_like(g))

    return PairList(new_idx, jax.tree_util.tree_map(take, old.history))


def brute_force_pairs(position, radius, group=None, groups=(0, 0)):
    """Reference contact set by all pairs (numpy): {(i, j): gap} for i < j with gap < 0."""
    x = np.asarray(position)
    r = np.asarray(radius)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    gap = d - r[:, None] - r[None]
    i, j = np.nonzero(np.triu(gap < 0, 1))
    if group is not None:
        g = np.asarray(group)
        a, b = groups
        keep = ((g[i] == a) & (g[j] == b)) | ((g[i] == b) & (g[j] == a))
        i, j = i[keep], j[keep]
    return {(int(p), int(q)): float(gap[p, q]) for p, q in zip(i, j)}


def _partner_table(pairs, n):
    """(N, K) table of each body's excluded partners, padded with a value no index takes."""
    pairs = np.asarray(pairs)
    deg = np.bincount(pairs.ravel(), minlength=n)
    k = max(int(deg.max()), 1)
    table = np.full((n, k), -1, np.int32)
    fill = np.zeros(n, int)
    for i, j in pairs.T:
        table[i, fill[i]] = j
        fill[i] += 1
        table[j, fill[j]] = i
        fill[j] += 1
    return jnp.asarray(table)


def _keep(x, r, cand, skin):
    n = x.shape[0]
    i, j = cand[0], cand[1]
    valid = (i < n) & (j < n)
    ic, jc = jnp.clip(i, 0, n - 1), jnp.clip(j, 0, n - 1)
    reach = r[ic] + r[jc] + skin
    return valid & (jnp.sum((x[jc] - x[ic]) ** 2, -1) < reach**2)


@partial(jax.jit, static_argnums=(3,))
@partial(jax.vmap, in_axes=(0, 0, 0, None))
def _count_pairs(x, r, cand, skin):
    return jnp.sum(_keep(x, r, cand, skin))


@partial(jax.jit, static_argnums=(3, 4))
@partial(jax.vmap, in_axes=(0, 0, 0, None, None))
def _compact_pairs(x, r, cand, skin, capacity):
    keep = _keep(x, r, cand, skin)
    slot = jnp.where(keep, jnp.cumsum(keep) - 1, capacity)
    out = jnp.full((2, capacity), x.shape[0], jnp.int32)
    out = out.at[:, slot].set(cand.astype(jnp.int32), mode="drop")
    # canonical (i, j) order, whatever jax-md's buffers held: the force sums then do not
    # depend on the list's allocation history, so a resumed run is bit-exact
    return out[:, jnp.lexsort((out[1], out[0]))]


@contextlib.contextmanager
def _quiet_index_casts():
    """jax-md's all-pairs search scatters int64 indices into int32 buffers when float64 is
    on; jax 0.10 warns (FutureWarning). The indices fit (fewer than 2^31 bodies)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="scatter inputs have incompatible types",
                                category=FutureWarning)
        yield


def prefers_all_pairs(cell_nbrs, n_searched):
    """Whether testing all pairs costs fewer distance tests than jax-md's cell list
    `cell_nbrs` would: each body is tested against the bodies of 3^3 cells of
    `cell_list_capacity` slots each, against n_searched bodies by all pairs. Measured on a
    1316-grain cloud of the reduced C5Q vessel (cell capacity 424, so 11448 tests a body
    against 1316): 0.60 s against 0.068 s a rebuild, the same candidates."""
    cap = getattr(cell_nbrs, "cell_list_capacity", None)
    return cap is not None and 27 * int(cap) >= n_searched


class PairFinder:
    """Host-side wrapper of one jax-md OrderedSparse neighbor list.

    `domain_lo/hi`: a box that must contain every body (jax-md assigns cells by truncation,
    so a body outside aliases onto another cell); it is padded to >= 3 cells per side so
    jax-md never silently falls back to all-pairs candidates (the finder chooses all pairs
    itself where they are cheaper: `allocate`). The search runs over the
    bodies of its two groups only: other bodies (the densely packed grid balls, for the
    grain-grain list) would inflate every cell's capacity, and with it the candidates.
    """

    def __init__(self, domain_lo, domain_hi, r_cutoff, skin, group=None, groups=(0, 0),
                 capacity_multiplier=1.5, exclude=None, n_bodies=None, pair_multiplier=None):
        """group (N,)/groups: keep only pairs between bodies of these two groups (None: all
        bodies). exclude: (2, B) pairs that must never appear (bonded pairs: they interact
        through their bond); it needs n_bodies. A pair is kept while its centres are closer
        than R_i + R_j + skin; jax-md's single cutoff r_cutoff + skin covers the largest."""
        self.capacity_multiplier = float(capacity_multiplier)
        # headroom of our compacted list (every slot costs a kernel evaluation each step);
        # capacity_multiplier sizes jax-md's candidate buffers (they cost only at rebuilds)
        self.pair_multiplier = float(pair_multiplier or capacity_multiplier)
        self.capacity = None
        # a list between two groups (grains and grid balls) starts nearly empty and fills as
        # they come into contact, about one pair per body of the smaller group: it starts
        # with room for that, instead of growing (and recompiling the time loop) again and again
        self.floor = 0
        partition, space = _jax_md_lists()

        self.lo = np.asarray(domain_lo, float)
        self.r_cutoff = float(r_cutoff)
        self.skin = float(skin)
        cutoff = self.r_cutoff + self.skin
        size = np.maximum(np.asarray(domain_hi, float) - self.lo, 3.05 * cutoff)
        self.box = size
        disp, _ = space.free()
        a, b = groups
        # the bodies searched (local index k is body members[k]); None: all of them
        self.members, g = None, None
        if group is not None:
            group = np.asarray(group, np.int32)
            mine = np.isin(group, groups)
            if not mine.all():
                self.members = jnp.asarray(np.nonzero(mine)[0].astype(np.int32))
            if a != b:                      # a subset of one group needs no group test
                g = jnp.asarray(group[mine])
                smaller = min(int(np.sum(group == a)), int(np.sum(group == b)))
                self.floor = int(np.ceil(self.pair_multiplier * smaller)) + 8
            n_bodies = len(group)
        partners = None
        if exclude is not None and np.size(exclude):
            searched = np.arange(n_bodies) if self.members is None else np.asarray(self.members)
            local = np.full(n_bodies, -1, np.int64)
            local[searched] = np.arange(len(searched))
            ex = local[np.asarray(exclude)]
            ex = ex[:, (ex >= 0).all(0)]     # pairs with a body outside the search never occur
            partners = _partner_table(ex, len(searched)) if ex.size else None

        def mask_fn(idx):
            n = idx.shape[0]
            jc = jnp.clip(idx, 0, n - 1)
            ok = idx < n
            if g is not None:
                gi, gj = g[:, None], g[jc]
                ok &= ((gi == a) & (gj == b)) | ((gi == b) & (gj == a))
            if partners is not None:
                ok &= ~jnp.any(idx[:, :, None] == partners[:, None, :], axis=-1)
            return jnp.where(ok, idx, n)

        if g is None and partners is None:
            mask_fn = None
        kw = dict(format=partition.NeighborListFormat.OrderedSparse, custom_mask_function=mask_fn,
                  capacity_multiplier=capacity_multiplier)

        def lists(all_pairs):
            fns = partition.neighbor_list(disp, jnp.asarray(size), self.r_cutoff,
                                          dr_threshold=self.skin, disable_cell_list=all_pairs, **kw)
            # same cutoff, dr_threshold 0: its update always rebuilds (the skin check is ours)
            again = partition.neighbor_list(disp, jnp.asarray(size), cutoff, dr_threshold=0.0,
                                            disable_cell_list=all_pairs, **kw)
            return (fns, jax.jit(jax.vmap(again.update, in_axes=(0, 0))),
                    jax.jit(jax.vmap(again.update, in_axes=(0, None))))
        self._lists = lists
        self._by_mode = {}
        self.all_pairs = False
        self._use(False)

    def _use(self, all_pairs):
        """Search with jax-md's cell list (False) or by all pairs (True)."""
        if all_pairs not in self._by_mode:
            self._by_mode[all_pairs] = self._lists(all_pairs)
        self._fns, self._rebuild, self._rebuild_from = self._by_mode[all_pairs]
        self.all_pairs = all_pairs

    def shift(self, x):
        if self.members is not None:
            x = x[:, self.members]
        return x - jnp.asarray(self.lo, x.dtype)

    def candidates(self, nbrs, n_bodies):
        """jax-md's candidate pairs (B, 2, C) as body indices (empty slots n_bodies)."""
        if self.members is None:
            return nbrs.idx
        m = self.members
        return jnp.where(nbrs.idx < m.shape[0], m[jnp.clip(nbrs.idx, 0, m.shape[0] - 1)],
                         n_bodies).astype(jnp.int32)

    def allocate(self, xs, extra_capacity=0):
        """Batched positions (B, N, 3) -> batched NeighborList, grown until no member overflows.

        Every member shares one capacity (the static fields of a vmapped list must agree):
        the template is allocated on one member and grown from whichever overflowed. The
        search is jax-md's cell list unless its cells are so full that each body would be
        tested against more candidates (27 cells x the cell capacity) than there are bodies
        (`prefers_all_pairs`): a small vessel a few grain sizes wide, or an overlapping
        cloud; then every pair is tested instead, which finds the same candidates (the
        compacted list is in canonical order, so the forces do not change by a bit)."""
        xs = self.shift(xs)
        self._use(False)
        k, extra = 0, extra_capacity
        while True:
            with _quiet_index_casts():
                template = self._fns.allocate(xs[k], extra_capacity=extra)
            if not self.all_pairs and prefers_all_pairs(template, xs.shape[1]):
                self._use(True)
                continue
            with _quiet_index_casts():
                nbrs = self._rebuild_from(xs, template)
            over = np.asarray(nbrs.did_buffer_overflow).astype(bool)
            if not over.any():
                return nbrs
            k, extra = int(np.argmax(over)), max(2 * extra, 1)

    def rebuild(self, xs, nbrs):
        """Rebuild at the current capacity; returns (nbrs, overflowed)."""
        with _quiet_index_casts():
            new = self._rebuild(self.shift(xs), nbrs)
        return new, bool(np.any(np.asarray(new.did_buffer_overflow)))

    def compact(self, xs, rs, nbrs, grow=False, keep=None):
        """Keep jax-md's candidates (`nbrs`) that can interact before the next rebuild (centre distance
        < R_i + R_j + skin: jax-md's cutoff is the largest such sum, so for a polydisperse
        packing most of its candidates never can) in a list of our own capacity. `keep`
        (B, 2, K; empty slots N): pairs merged in whatever their distance (wet bridges),
        each pair once. Returns (idx (B, 2, capacity), overflowed); grow=True first sizes
        the capacity to the count times the pair multiplier (at least 4x the old one)."""
        n = xs.shape[1]
        cand = self.candidates(nbrs, n)
        need = int(np.asarray(_count_pairs(xs, rs, cand, self.skin)).max(initial=0))
        if keep is not None and (grow or self.capacity is None):   # the exact merged count
            wide = need + 8
            tmp = _compact_pairs(xs, rs, cand, self.skin, wide)
            need = int(np.max(_merge_pairs(tmp, keep, n, wide + keep.shape[-1])[1]))
        if grow or self.capacity is None or need > self.capacity:
            if not grow and self.capacity is not None:
                return None, True
            size = max(int(np.ceil(need * self.pair_multiplier)) + 8, self.floor, 8)
            if self.capacity is not None:
                # outgrown (a packing that flows into a grid grows its grain-grid list by
                # 2x again and again): every new size recompiles the time loop, so grow at
                # least 4x, up to the pairs jax-md found
                found = int(np.asarray(jnp.sum(cand[:, 0] < n, axis=-1)).max(initial=0))
                found += 0 if keep is None else keep.shape[-1]
                size = max(size, min(4 * self.capacity, found + 8))
            self.capacity = size
        idx = _compact_pairs(xs, rs, cand, self.skin, self.capacity)
        if keep is None:
            return idx, False
        idx, unique = _merge_pairs(idx, keep, n, self.capacity)
        return idx, int(np.max(unique)) > self.capacity


@partial(jax.jit, static_argnums=(2, 3))
@partial(jax.vmap, in_axes=(0, 0, None, None))
def _merge_pairs(idx, keep, n, capacity):
    """Union of two (2, *) pair arrays (empty slots n) in canonical (i, j) order, each pair
    once, in `capacity` slots; and the number of distinct pairs."""
    both = jnp.concatenate([idx, keep.astype(jnp.int32)], axis=1)
    ok = (both[0] < n) & (both[1] < n)
    i, j = jnp.where(ok, both[0], n), jnp.where(ok, both[1], n)
    order = jnp.lexsort((j, i))
    i, j = i[order], j[order]
    first = jnp.concatenate([jnp.ones((1,), bool), (i[1:] != i[:-1]) | (j[1:] != j[:-1])])
    real = first & (i < n)
    slot = jnp.where(real, jnp.cumsum(real) - 1, capacity)
    out = jnp.full((2, capacity), n, jnp.int32)
    out = out.at[:, slot].set(jnp.stack([i, j]), mode="drop")
    return out, jnp.sum(real)

"""Time-sharing over a sequence of copy patterns: one linear programme over all their columns.

One copy pattern (a family and a copy bit per robot, docs/ensemble.md sec. 3) gives one
velocity per dictionary forcing of its family: a cone of displacements, too narrow at large N
for the goals' displacement to lie in it, or only at the price of long detours. A plan that
visits several patterns in turn adds their cones. The patterns are linked by *transitions*
(:class:`Transitions`): a forcing ``j`` of one pattern held to settle, a rotation, a forcing
``k`` held to settle. The dynamics are symmetric under ``phi -> phi + pi``, so robot ``i``
lands in its copy XOR ``flip_i(j, r, k)``, whatever pattern the transition leaves.

The shortest plan for a given sequence of patterns is a linear programme (minimise the total
dwell time subject to ``V t = D``, ``t`` at least the settle times where the blocks are linked),
solved by HiGHS (``scipy.optimize.linprog``), deterministic. A miss is allowed at a large price
per metre, so every sequence has a plan. The sequence grows greedily from the patterns the
measured headings enter: the programme's duals price every transition out of the last pattern
(the reduced cost of the new pattern's best column), and the best few are solved. The plan is
then corrected for its transients by a sequential linear programme on the model's own map
(docs/ensemble.md, sec. 4, pooled time-sharing).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from .cost import PlanCost

__all__ = ['pooled_plans', 'Transitions']


def _settle(d, j) -> float:
    """How long forcing ``j`` is held where a pooled plan needs every robot settled (on
    entering a pattern, before a transition): pool_settle_taus of the slowest robot's time
    constants [s]."""
    return d.settle_time(j) * d.tuning.pool_settle_taus / d.tuning.settle_taus


class Transitions:
    """Transitions between copy patterns: a forcing ``j`` held to settle, a rotating segment
    ``r`` (the circular forcing, at which every robot turns at its own rate), then a forcing
    ``k`` held to settle. Robot ``i`` ends in the copy ``bits_i XOR flip_i(j, r, k)``: the copy
    ``k`` settles it in from ``j``'s copy-0 heading turned by ``r``. Only transitions that
    start ``k`` with every robot at least margin_rad from its unstable heading are kept
    (which copy a robot reaches must not rest on a small heading error).

    Per family ``f`` of ``j``: ``flips[f]`` the distinct flip vectors ``(F, N)`` (0/1),
    ``family[f]`` the family each leaves the robots in (``k``'s), and ``triples[f]`` per flip
    the ``(j, r, k)`` that make it (``(P, 3)``, ``r`` a row of ``rotations``: ``th``,
    ``log s``, ``T``).
    """

    def __init__(self, dictionary, tuning, period_s: float = 0.0):
        d = dictionary
        valid = np.all(np.isfinite(d.heading), axis=1)
        settle = np.array([_settle(d, j) if valid[j] else np.inf for j in range(len(d.z))])
        short = [np.flatnonzero(valid & (d.family == f)) for f in (0, 1)]
        short = [js[np.argsort(settle[js], kind='stable')][:tuning.pool_exits] for js in short]
        ks = np.concatenate(short)
        T = d.tau_ref * tuning.rotation_step_taus * np.arange(1, tuning.rotation_steps + 1)
        if period_s > 0:
            T = np.unique(np.maximum(np.round(T / period_s), 1.0) * period_s)
        th, ls, TT = np.meshgrid([0.25 * np.pi, -0.25 * np.pi],
                                 np.linspace(*d.ls, tuning.n_stiffnesses), T, indexing='ij')
        self.rotations = np.stack([th.ravel(), ls.ravel(), TT.ravel()], axis=-1)   # (R, 3)
        ra, rb, rs = d.forcing_of(self.rotations)
        a, b, s = d.abs
        weights = 2 ** np.arange(d.n)
        self.flips, self.family, self.triples = [], [], []
        for js in short:
            if not (js.size and ks.size):
                self.flips.append(np.zeros((0, d.n), int))
                self.family.append(np.zeros(0, int))
                self.triples.append([])
                continue
            turned = d.model.heading_after(d.heading[js][:, None, :], ra[None, :], rb[None, :],
                                           rs[None, :], self.rotations[None, :, 2])
            h, _, margin = d.model.settled(turned[:, :, None, :], a[ks], b[ks], s[ks],
                                           margin=True)                  # (J, R, K, N)
            ok = np.all(np.isfinite(h), axis=-1) & (np.min(margin, axis=-1) >= tuning.margin_rad)
            flip = d.bits(h, d.family[ks][:, None])
            pj, pr, pk = np.nonzero(ok)
            codes = flip[pj, pr, pk] @ weights + d.family[ks[pk]] * 2 ** d.n
            uniq, inverse = np.unique(codes, return_inverse=True)
            self.flips.append((uniq[:, None] % 2 ** d.n >> np.arange(d.n)) % 2)
            self.family.append((uniq >> d.n).astype(int))
            triples = np.stack([js[pj], pr, ks[pk]], axis=-1)
            order = np.argsort(inverse, kind='stable')
            bounds = np.searchsorted(inverse[order], np.arange(len(uniq) + 1))
            self.triples.append([triples[order[lo:hi]] for lo, hi in zip(bounds, bounds[1:])])


class _Sequence:
    """A sequence of copy patterns and the transitions linking them: the head (plan rows from
    the measured headings to the first block's entry), then per block its family,
    bits, entry column (held to settle) and the transition out of it (``(j, r, k)`` of
    :class:`Transitions`, ``None`` for the last block)."""

    def __init__(self, head, blocks):
        self.head = list(head)
        self.blocks = blocks

    def extended(self, triple, family, bits):
        blocks = [list(b) for b in self.blocks]
        blocks[-1][3] = triple
        blocks.append([family, np.asarray(bits), int(triple[2]), None])
        return _Sequence(self.head, blocks)


class _Programme:
    """The linear programme of a sequence: columns, their least dwell times and the velocity
    matrix, in units of the fastest robot's top speed (so times and misses are in seconds).
    Per block, every column of its pattern (free), then its entry and its exit as columns of
    their own, each held at least its settle time: ``role`` 0, 1, 2 (free, entry, exit)."""

    def __init__(self, cost: PlanCost, seq: _Sequence, speed, offset):
        d = cost.dictionary
        cols, blocks, roles, V, lower = [], [], [], [], []
        for m, (fam, bits, entry, out) in enumerate(seq.blocks):
            idx, Vm = d.columns(fam, bits)
            forced = [(1, entry)] + ([] if out is None else [(2, int(out[0]))])
            for role, j in forced:
                k = int(np.flatnonzero(idx == j)[0])
                idx = np.append(idx, j)
                Vm = np.hstack([Vm, Vm[:, k:k + 1]])
            n_free = len(idx) - len(forced)
            cols.append(idx)
            blocks.append(np.full(len(idx), m))
            roles.append(np.concatenate([np.zeros(n_free, int), [r for r, _ in forced]]))
            V.append(Vm)
            lower.append(np.concatenate([np.zeros(n_free),
                                         [_settle(d, j) for _, j in forced]]))
        self.idx = np.concatenate(cols)
        self.block = np.concatenate(blocks)
        self.role = np.concatenate(roles)
        self.V = np.hstack(V)
        self.lower = np.concatenate(lower)
        self.speed = speed
        self.seq = seq
        self.offset = offset

    @staticmethod
    def transition_offset(cost: PlanCost, trans, bits, triple, next_bits):
        """What a transition ``(j, r, k)`` moves the robots beyond ``k``'s settled velocity
        over its settle time (the rotation, and the turn onto ``k``), from the robots settled
        under ``j`` in copies ``bits``: ``(N, 2)`` [m], exact in the model."""
        d = cost.dictionary
        j, r, k = (int(v) for v in triple)
        phi = d.heading[j] + np.pi * np.asarray(bits)
        zero = np.zeros(d.n)
        rows = np.array([trans.rotations[r], [*d.z[k], _settle(d, k)]])
        xe, ye, _ = d.model.rollout(zero, zero, phi, d.segments(rows))
        sign = 1.0 - 2.0 * np.asarray(next_bits)
        return (np.stack([xe, ye], -1)
                - _settle(d, k) * sign[:, None] * d.velocity[k])

    def solve(self, D, weight, allowed=None):
        """Dwell times, the objective (seconds, misses priced at ``weight`` seconds per
        second of travel at top speed) and the duals of the displacement rows; only the
        ``allowed`` columns (a mask; all by default) may dwell."""
        n_t, n_r = self.V.shape[1], self.V.shape[0]
        A = np.hstack([self.V / self.speed, np.eye(n_r), -np.eye(n_r)])
        c = np.concatenate([np.ones(n_t), np.full(2 * n_r, weight)])
        ub = [None] * n_t if allowed is None else [None if a else 0.0 for a in allowed]
        bounds = ([(lo, hi) for lo, hi in zip(self.lower, ub)]
                  + [(0, None)] * (2 * n_r))
        res = linprog(c, A_eq=A, b_eq=(D - self.offset).ravel() / self.speed, bounds=bounds,
                      method='highs')
        if res.status != 0:
            return None, np.inf, None
        return res.x[:n_t], float(res.fun), np.asarray(res.eqlin.marginals)

    def plan(self, cost: PlanCost, trans: Transitions, t, with_columns: bool = False):
        """The plan of dwell times ``t``: the head, then per block its entry, the other active
        columns in order of ellipse angle, its exit, and the rotation to the next block.
        ``with_columns``: also each row's column of the programme (-1: head, rotation)."""
        d, tuning = cost.dictionary, cost.tuning
        rows = [list(r) for r in self.seq.head]
        var = [-1] * len(rows)
        active = (t > tuning.min_dwell_taus * d.tau_ref) | (self.role > 0)
        for m, (_, _, _, out) in enumerate(self.seq.blocks):
            here = np.flatnonzero((self.block == m) & active)
            key = np.where(self.role[here] == 1, -np.inf,
                           np.where(self.role[here] == 2, np.inf, d.z[self.idx[here], 0]))
            order = here[np.argsort(key, kind='stable')]
            rows += [[*d.z[self.idx[c]], t[c]] for c in order]
            var += [int(c) for c in order]
            if out is not None:
                rows.append(list(trans.rotations[out[1]]))
                var.append(-1)
        z = np.array(rows, float).reshape(-1, 3)
        return (z, np.array(var, int)) if with_columns else z


def _extend(cost: PlanCost, trans: Transitions, seq: _Sequence, prog: _Programme, y, D, weight,
            best):
    """The best of the sequence extended by one transition out of its last block (the
    transitions priced by the duals ``y``, the best few solved), if it beats ``best``."""
    d, tuning = cost.dictionary, cost.tuning
    fam, bits = seq.blocks[-1][0], seq.blocks[-1][1]
    flips = trans.flips[fam]
    if not len(flips):
        return None
    last = np.flatnonzero(prog.block == len(seq.blocks) - 1)
    reduced, min_reduced = [], np.empty(len(flips))
    y2 = y.reshape(d.n, 2)
    for f in range(len(flips)):
        to = trans.family[fam][f]
        idx, V0 = d.columns(to, np.zeros(d.n, int))
        # y . (sign_i v_ci), the sign of robot i being that of its copy in the new pattern.
        g = (y2[:, :, None] * V0.reshape(d.n, 2, -1)).sum(axis=1) / prog.speed   # (N, J')
        sign = 1.0 - 2.0 * (bits ^ flips[f])
        r = 1.0 - sign @ g
        reduced.append((idx, r))
        min_reduced[f] = r.min() if r.size else np.inf
    out = None
    for f in np.argsort(min_reduced, kind='stable')[:tuning.pool_tries]:
        if not min_reduced[f] < 0:
            break
        idx, r = reduced[f]
        triples = trans.triples[fam][f]
        # The transition whose forced dwells cost least at the current duals.
        free = last[prog.role[last] == 0]
        rj = 1.0 - (y @ prog.V[:, free[np.searchsorted(prog.idx[free], triples[:, 0])]]
                    ) / prog.speed
        rk = r[np.searchsorted(idx, triples[:, 2])]
        forced = (np.array([_settle(d, j) for j in triples[:, 0]]) * rj
                  + trans.rotations[triples[:, 1], 2]
                  + np.array([_settle(d, k) for k in triples[:, 2]]) * rk)
        triple = triples[np.argmin(forced)]
        cand = seq.extended(triple, trans.family[fam][f], bits ^ flips[f])
        p = _Programme(cost, cand, prog.speed,
                       prog.offset + _Programme.transition_offset(cost, trans, bits, triple,
                                                                  bits ^ flips[f]))
        t, obj, yy = p.solve(D, weight)
        if t is not None and obj < best[0] and (out is None or obj < out[0]):
            out = (obj, cand, p, t, yy)
    return out


def _entries(d, trans: Transitions, phi, margin_rad):
    """The patterns the measured headings ``phi`` enter: a dictionary forcing ``k`` held to
    settle, alone or after a rotation of :class:`Transitions`, kept only where every robot
    starts ``k`` at least ``margin_rad`` from its unstable heading. One per pattern, the
    quickest: ``[(head rows, family, bits, k)]``."""
    valid = np.flatnonzero(np.all(np.isfinite(d.heading), axis=1))
    a, b, s = d.abs
    ra, rb, rs = d.forcing_of(trans.rotations)
    turned = np.vstack([phi[None, :],
                        d.model.heading_after(phi, ra, rb, rs, trans.rotations[:, 2])])
    h, _, margin = d.model.settled(turned[:, None, :], a[valid][None, :], b[valid][None, :],
                                   s[valid][None, :], margin=True)       # (1 + R, J, N)
    ok = np.all(np.isfinite(h), axis=-1) & (np.min(margin, axis=-1) >= margin_rad)
    pr, pk = np.nonzero(ok)
    k = valid[pk]
    bits = d.bits(h[pr, pk], d.family[k][:, None])
    codes = bits @ (2 ** np.arange(d.n)) + d.family[k] * 2 ** d.n
    settle = np.array([_settle(d, j) for j in k])
    took = np.where(pr > 0, trans.rotations[np.maximum(pr - 1, 0), 2], 0.0) + settle
    order = np.lexsort((took, codes))
    if not order.size:
        return []
    first = order[np.r_[True, codes[order][1:] != codes[order][:-1]]]
    return [([] if pr[i] == 0 else [list(trans.rotations[pr[i] - 1])], int(d.family[k[i]]),
             bits[i], int(k[i])) for i in first]


def _through_transients(cost: PlanCost, trans: Transitions, prog: _Programme, t, state,
                        targets, speed, weight) -> np.ndarray:
    """The plan of dwell times ``t`` corrected for what the straight-line programme leaves
    out (the turns between forcings, and forcings held shorter than their settling): a
    sequential linear programme on the dwell times of the forcings the plan uses, in their
    order, each step's map from dwell times to final positions the model's own (forward
    differences of one batch of rollouts), within a trust region that halves when a step
    does not lower the programme's objective. Returns the plan of least cost on the way."""
    d, tuning = cost.dictionary, cost.tuning
    t = np.maximum(t, prog.lower)
    used = np.flatnonzero((t > tuning.min_dwell_taus * d.tau_ref) | (prog.role > 0))

    def plan_of(t):
        return prog.plan(cost, trans, t, with_columns=True)

    def merit(X, t):
        miss = np.abs(X - targets).sum() / speed
        return float(t[used].sum() + weight * miss)

    z, var = plan_of(t)
    c_z, X = cost(z[None], state, targets)
    kept = (c_z[0], z)
    m = merit(X[0], t)
    radius = tuning.pool_trust_taus * d.tau_ref
    for _ in range(tuning.pool_transient_rounds):
        rows = np.flatnonzero(var >= 0)
        h = tuning.pool_step_taus * d.tau_ref
        Z = np.tile(z, (len(rows) + 1, 1, 1))
        Z[np.arange(1, len(rows) + 1), rows, 2] += h
        _, Xs = cost(Z, state, targets)
        J = ((Xs[1:] - Xs[0]).reshape(len(rows), -1) / h).T             # (2N, rows)
        # The map from the used columns' dwell times (a column dropped to no dwell has no
        # row, and stays at none).
        A = np.zeros((J.shape[0], len(used)))
        A[:, np.searchsorted(used, var[rows])] = J
        rhs = (targets - Xs[0]).ravel() + A @ t[used]
        lo = np.maximum(prog.lower[used], t[used] - radius)
        hi = t[used] + radius
        n_r = A.shape[0]
        res = linprog(np.concatenate([np.ones(len(used)), np.full(2 * n_r, weight)]),
                      A_eq=np.hstack([A / speed, np.eye(n_r), -np.eye(n_r)]),
                      b_eq=rhs / speed,
                      bounds=list(zip(lo, hi)) + [(0, None)] * (2 * n_r), method='highs')
        if res.status != 0:
            break
        t_new = t.copy()
        t_new[used] = res.x[:len(used)]
        z_new, var_new = plan_of(t_new)
        c_new, X_new = cost(z_new[None], state, targets)
        if c_new[0] < kept[0]:
            kept = (c_new[0], z_new)
        m_new = merit(X_new[0], t_new)
        if m_new < m:
            t, z, var, m = t_new, z_new, var_new, m_new
        else:
            radius *= 0.5
    return kept[1]


def pooled_plans(cost: PlanCost, trans: Transitions, state, targets) -> list[np.ndarray]:
    """Plans of the pool_starts best starting patterns, each grown into a sequence of at
    most pool_blocks patterns (see the module's docstring), then corrected for the
    transients (:func:`_through_transients`)."""
    d, tuning = cost.dictionary, cost.tuning
    x, y_, phi = state
    xy = np.stack([x, y_], -1)
    D = targets - xy
    speed = float(np.max(d.top_speed()))
    if not speed > 0:
        return []
    weight = tuning.pool_miss_weight
    starts = []
    for head, fam, bits, k in _entries(d, trans, phi, tuning.margin_rad):
        seq = _Sequence(head, [[fam, np.asarray(bits), k, None]])
        # The head, and the turn onto the first block's entry, from the measured headings.
        rows = np.vstack([np.reshape(head, (-1, 3)), [[*d.z[k], _settle(d, k)]]])
        xe, ye, _ = d.model.rollout(x, y_, phi, d.segments(rows))
        sign = 1.0 - 2.0 * np.asarray(bits)
        offset = (np.stack([xe, ye], -1) - xy
                  - _settle(d, k) * sign[:, None] * d.velocity[k])
        prog = _Programme(cost, seq, speed, offset)
        t, obj, y = prog.solve(D, weight)
        if t is not None:
            starts.append((obj, seq, prog, t, y))
    starts.sort(key=lambda r: r[0])
    plans = []
    for best in starts[:tuning.pool_starts]:
        while len(best[1].blocks) < tuning.pool_blocks:
            nxt = _extend(cost, trans, best[1], best[2], best[4], D, weight, best)
            if nxt is None or nxt[0] > (1.0 - tuning.pool_min_gain) * best[0]:
                if nxt is not None and nxt[0] < best[0]:
                    best = nxt
                break
            best = nxt
        _, seq, prog, t, _ = best
        plans.append(_through_transients(cost, trans, prog, t, state, targets, speed, weight))
    return plans

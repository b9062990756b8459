"""Interaction-label suggestions from perturbed passive dynamics (paper Sect. 4.1), learned from states alone.

Method (the paper's Sect. 4.1 remark that the interaction status "could in principle be learned autonomously
by determining whether or not the passive dynamics of the object have been perturbed"), using only the
pipeline's graph, robot and variable types/ranges and the logged states; label columns are never read:

1. Passive dynamics and noise, per object variable, from the data: a robust linear drift
   x(t+1) - x(t) = a + b x(t), fitted on the steps it explains (most steps are passive), with a noise
   scale from a low quantile of the residuals. A variable is *perturbed* at t -> t+1 when its residual is
   beyond `threshold` noise scales (and beyond a floor tied to the variable's range); the robot's own
   motion, driven by commands, counts as a perturbation of the robot.
2. Explanation: each edge i -> j gets a linear map from i's perturbation (and, for non-robot parents, i's
   displacement from where the episode started, for effects that act while i is held in place) to j's
   perturbation, fitted on the steps where both happen and refined by assigning each perturbed step of j
   to the one incoming edge that explains most of it (at least `explain` of its squared size). Between
   two objects with edges both ways (co-variation cannot tell the direction) the step goes to the side
   that is itself driven from the robot at that step: the robot, or an object with an active incoming
   edge from elsewhere (propagation outward from the robot).
3. Evidence per transition: support (j's perturbation explained by the edge), contradiction (i moved as
   the map says should move j, and j did not follow), or neutral. Following is judged on the change the
   map predicts, not on all that j did: the share of the predicted change that j carried out. j doing
   more (further the same way, or in variables the map predicts little or nothing for: water pouring
   from a cup the hand tilts) shows another cause at work, or the edge acting through j's own state,
   which a map of changes does not see; that leaves the step unexplained (no support), but it is no sign
   that the edge is off. (Judged by the share of j's whole perturbation the map explains, each tilting
   step of a pour read as the cup not following the hand: hand/cup was switched off mid-pour, those
   steps became passive samples of the cup, its learned passive dynamics poured by themselves, and the
   planner found nothing that pours.) A hysteresis keeps the status through neutral steps; a neutral
   run between differing statuses switches just after the predecessor's last (switching on) or first
   (switching off) change in it. Gaps up to `fill` rows are filled and runs shorter than `min_rows`
   dropped.
4. Place: where an edge's supported steps all sit within `place_radius` (a fraction of each variable's
   range) of one configuration in the continuous variables the robot carries (its own, and those that
   co-move with it), and that place covers at most `max_place_share` of the rows, the edge is proposed
   wherever the configuration is in that place, effect seen or not (a cup under a spout with nothing
   flowing).

Timing (docs/log-format.md): evidence about transition t -> t+1, and a configuration at t, speak for grid row
t+1. Row k active is returned as the half-open interval [times_s[k], times_s[k+1]) (the last row ends one
control period later), merged into runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ichain_cli.logs.frames import Episode
from ichain_cli.spec import Pipeline

Interval = tuple[float, float]


@dataclass(frozen=True)
class Settings:
    """Knobs of `suggest_labels` (paper Sect. 4.1); the defaults are the documented method."""

    threshold: float = 4.0          # a change beyond this many noise scales is a perturbation
    floor: float = 1e-3             # ... and beyond this fraction of the variable's range
    explain: float = 0.5            # an edge explains a step when it accounts for this share of it
    fill: int = 2                   # gaps of at most this many rows between active runs are filled
    min_rows: int = 2               # evidence-only runs shorter than this are dropped (blips)
    place_radius: float = 0.05      # place tolerance, as a fraction of each variable's range
    max_place_share: float = 0.5    # a "place" holding more of the rows than this is no place
    min_support: int = 3            # supported steps needed before a place is learned


@dataclass
class _Data:
    """One episode's states as arrays: per object (n+1, d) values."""

    states: dict[str, np.ndarray]
    n: int


@dataclass
class _Model:
    """What `suggest_labels` learns from the context: noise, scales, edge maps, places."""

    drift: dict[str, np.ndarray] = field(default_factory=dict)      # obj -> (2, d): a, b
    sigma: dict[str, np.ndarray] = field(default_factory=dict)      # obj -> (d,) noise scale
    cut: dict[str, np.ndarray] = field(default_factory=dict)        # obj -> (d,) perturbation threshold
    typical: dict[str, np.ndarray] = field(default_factory=dict)    # obj -> (d,) typical perturbation
    maps: dict[str, np.ndarray] = field(default_factory=dict)       # edge -> (d_j, d_features)
    places: dict[str, tuple[list[tuple[str, int]], np.ndarray]] = field(default_factory=dict)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean row masks (1.0 when both are empty)."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    union = int((a | b).sum())
    return 1.0 if union == 0 else int((a & b).sum()) / union


def intervals_to_rows(intervals: Sequence[Interval], times_s: np.ndarray) -> np.ndarray:
    """The boolean row mask of half-open [start_s, end_s) intervals on grid times `times_s`."""
    rows = np.zeros(len(times_s), dtype=bool)
    for start, end in intervals:
        rows |= (times_s >= start) & (times_s < end)
    return rows


def rows_to_intervals(rows: np.ndarray, times_s: np.ndarray, period_s: float) -> list[Interval]:
    """Runs of active rows as half-open [start_s, end_s) intervals; a run's end is the next row's time."""
    rows = np.asarray(rows, dtype=bool)
    edges = np.flatnonzero(np.diff(np.r_[0, rows.astype(np.int8), 0]))
    ends = np.r_[times_s, times_s[-1] + period_s] if len(times_s) else np.zeros(1)
    return [(float(times_s[s]), float(ends[e])) for s, e in zip(edges[::2], edges[1::2])]


def suggest_labels(episode: Episode, p: Pipeline, *, edges: Sequence[str] | None = None,
                   context: Sequence[Episode] = (), settings: Settings = Settings()) -> dict[str, list[Interval]]:
    """Proposed active intervals per labelled edge (default: every labelled edge of p the episode covers),
    as half-open [start_s, end_s) in seconds from the episode's first grid row (episode.times_s):
    the edge's label at grid row k is proposed True iff start_s <= times_s[k] < end_s.

    Learned from the states of `episode` and `context` (other episodes of `p`; labels are never read) by
    the perturbed-passive-dynamics method of the paper's Sect. 4.1, as the module docstring describes.
    """
    wanted = [e for e in (edges if edges is not None else p.labelled_edges)
              if e in p.edges and not p.edges[e].always_active]
    wanted = [e for e in wanted if all(o in episode.objects for o in (p.edges[e].from_, p.edges[e].to))]
    if not wanted:
        return {}
    episodes = [episode] + [c for c in context if c is not episode]
    datas = [_data(ep, p) for ep in episodes]
    model = _fit(p, datas, settings)
    rows = _propose(p, model, datas[0], wanted, settings)
    times = episode.times_s
    period = episode.period_ns / 1e9
    return {e: rows_to_intervals(rows[e], times, period) for e in wanted}


# -- data ----------------------------------------------------------------------------------

def _data(ep: Episode, p: Pipeline) -> _Data:
    states = {}
    for obj in ep.objects:
        cols = p.columns(obj)
        states[obj] = ep.frame[cols].to_numpy(dtype=np.float64)
    return _Data(states, ep.n_transitions)


def _width(p: Pipeline, obj: str) -> np.ndarray:
    out = []
    for var in p.objects[obj].variables.values():
        out.append(1.0 if var.range is None else float(var.range[1] - var.range[0]) or 1.0)
    return np.array(out)


def _continuous(p: Pipeline, obj: str) -> np.ndarray:
    return np.array([v.type != "bool" for v in p.objects[obj].variables.values()])


def _residual(model: _Model, obj: str, s: np.ndarray) -> np.ndarray:
    a, b = model.drift[obj]
    return s[1:] - s[:-1] - (a + b * s[:-1])


def _perturbation(model: _Model, obj: str, s: np.ndarray) -> np.ndarray:
    """(n, d) residuals in typical-perturbation units, zero where within the noise."""
    r = _residual(model, obj, s)
    return np.where(np.abs(r) > model.cut[obj], r / model.typical[obj], 0.0)


def _features(p: Pipeline, model: _Model, obj: str, s: np.ndarray) -> np.ndarray:
    """(n, f) what parent `obj` offers at each transition: its perturbation and, unless it is the robot,
    its displacement at t from where the episode started (zero within the noise)."""
    z = _perturbation(model, obj, s)
    if obj == p.robot:
        return z
    disp = s[:-1] - s[:1]
    disp = np.where(np.abs(disp) > model.cut[obj], disp / _width(p, obj), 0.0)
    return np.hstack([z, disp])


# -- fitting -------------------------------------------------------------------------------

def _fit(p: Pipeline, datas: list[_Data], st: Settings) -> _Model:
    model = _Model()
    for obj in p.objects:
        blocks = [d.states[obj] for d in datas if obj in d.states and d.n > 0]
        if not blocks:
            continue
        x = np.concatenate([b[:-1] for b in blocks])
        dx = np.concatenate([b[1:] - b[:-1] for b in blocks])
        width = _width(p, obj)
        a, b, sigma = _robust_drift(x, dx, width * st.floor)
        model.drift[obj] = np.vstack([a, b])
        model.sigma[obj] = sigma
        model.cut[obj] = np.maximum(st.threshold * sigma, width * st.floor * st.threshold)
        r = dx - (a + b * x)
        big = np.abs(r) > model.cut[obj]
        model.typical[obj] = np.array([np.median(np.abs(r[big[:, k], k])) if big[:, k].any() else width[k]
                                       for k in range(len(width))])
    _fit_maps(p, model, datas, st)
    _fit_places(p, model, datas, st)
    return model


def _robust_drift(x: np.ndarray, dx: np.ndarray, floor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per variable, dx = a + b x on the steps it explains; the noise from the 20% quantile of |residual|."""
    d = x.shape[1]
    a, b, sigma = np.zeros(d), np.zeros(d), np.zeros(d)
    for k in range(d):
        keep = np.abs(dx[:, k]) <= np.quantile(np.abs(dx[:, k]), 0.5)   # start from the quieter half
        ak = bk = 0.0
        s = floor[k]
        for _ in range(4):
            xs, ys = x[keep, k], dx[keep, k]
            if len(xs) >= 3 and np.ptp(xs) > 0:
                bk, ak = np.polyfit(xs, ys, 1)
            elif len(xs):
                ak, bk = float(np.median(ys)), 0.0
            r = dx[:, k] - (ak + bk * x[:, k])
            # Mostly exactly unchanged: a noise-free variable. Otherwise the steps held exactly (a noisy
            # value stuck at a range end) show no noise and are left out of its estimate.
            live = np.abs(r[dx[:, k] != 0])
            exact = np.mean(dx[:, k] == 0) > 0.5
            s = floor[k] if exact or not live.size else max(float(np.quantile(live, 0.2)) / 0.2533, floor[k])
            keep = np.abs(r) <= 3 * s
        a[k], b[k], sigma[k] = ak, bk, s
    return a, b, sigma


def _incoming(p: Pipeline) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for e in p.interactions:
        out.setdefault(e.to, []).append(e.name)
    return out


def _mutual(p: Pipeline, edge: str) -> bool:
    e = p.edges[edge]
    return f"{e.to}/{e.from_}" in p.edges


def _lstsq(F: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """W with Z ~ F W^T, lightly regularised."""
    if len(F) == 0:
        return np.zeros((Z.shape[1], F.shape[1]))
    lam = 1e-3 * len(F)
    W = np.linalg.solve(F.T @ F + lam * np.eye(F.shape[1]), F.T @ Z)
    return W.T


def _explained(Z: np.ndarray, F: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Per row, the share of j's perturbation the map accounts for: per perturbed variable the explained
    part of its square (0 to 1), averaged over those variables (-inf where nothing is perturbed)."""
    moved = Z != 0
    res = (Z - F @ W.T) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        part = np.clip(1.0 - res / np.where(moved, Z ** 2, 1.0), 0.0, 1.0)
        count = moved.sum(axis=1)
        return np.where(count > 0, (part * moved).sum(axis=1) / np.maximum(count, 1), -np.inf)


def _followed(Z: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Per row, the share of the predicted change P that j's perturbation Z carried out: per variable the
    part of its predicted change that happened (Z as a fraction of P, from 0 when j stayed or went the
    other way to 1 when it went as far or further), weighted by the predicted square. What j does beyond
    the prediction, further the same way or in variables it predicts little or nothing for (water
    pouring from a cup the hand tilts), does not count against it (-inf where nothing is predicted)."""
    size = (P ** 2).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        done = np.clip(np.where(P != 0, Z / np.where(P != 0, P, 1.0), 0.0), 0.0, 1.0)
        missed = (((1.0 - done) * P) ** 2).sum(axis=1)
        return np.where(size > 0, 1.0 - missed / np.where(size > 0, size, 1.0), -np.inf)


def _fit_maps(p: Pipeline, model: _Model, datas: list[_Data], st: Settings) -> None:
    """Each edge's linear map, by alternating: fit on the steps assigned to it, reassign each step."""
    for j, names in _incoming(p).items():
        if j not in model.drift:
            continue
        Zs, Fs = [], {n: [] for n in names}
        for d in datas:
            if j not in d.states or d.n <= 0:
                continue
            present = [n for n in names if p.edges[n].from_ in d.states]
            if not present:
                continue
            Zs.append(_perturbation(model, j, d.states[j]))
            for n in names:
                i = p.edges[n].from_
                if n in present:
                    Fs[n].append(_features(p, model, i, d.states[i]))
                else:
                    Fs[n].append(None)
        if not Zs:
            continue
        Z = np.concatenate(Zs)
        F: dict[str, np.ndarray] = {}
        avail: dict[str, np.ndarray] = {}
        for n in names:
            i = p.edges[n].from_
            width = len(p.objects[i].variables) * (1 if i == p.robot else 2)
            F[n] = np.concatenate([f if f is not None else np.zeros((len(z), width)) for f, z in zip(Fs[n], Zs)])
            avail[n] = np.abs(F[n]).sum(axis=1) > 0
        moved = np.abs(Z).sum(axis=1) > 0
        first = [n for n in names if not _mutual(p, n)]
        assign = {n: moved & avail[n] for n in first}
        explained = np.zeros(len(Z), dtype=bool)
        for _ in range(4):
            for n in first:
                model.maps[n] = _lstsq(F[n][assign[n]], Z[assign[n]])
            if not first:
                break
            share = np.vstack([np.where(avail[n], _explained(Z, F[n], model.maps[n]), -np.inf) for n in first])
            best = np.argmax(share, axis=0)
            explained = moved & (share.max(axis=0) >= st.explain)
            new = {n: explained & (best == k) for k, n in enumerate(first)}
            if all(np.array_equal(new[n], assign[n]) for n in first):
                break
            assign = new
        # Edges both ways: fitted on what the others leave unexplained (direction is settled per step).
        for n in names:
            if _mutual(p, n):
                use = moved & ~explained & avail[n]
                model.maps[n] = _lstsq(F[n][use], Z[use])
                keep = use & (_explained(Z, F[n], model.maps[n]) >= st.explain)
                model.maps[n] = _lstsq(F[n][keep], Z[keep])


def _carried(p: Pipeline, model: _Model, datas: list[_Data], st: Settings) -> dict[str, np.ndarray]:
    """Per object, the continuous variables the robot carries: its own, and those whose perturbation the
    robot's map accounts for (at least `explain` of their squared size over the steps they move)."""
    out = {p.robot: _continuous(p, p.robot)} if p.robot in p.objects else {}
    for e in p.interactions:
        if e.from_ != p.robot or e.name not in model.maps:
            continue
        W = model.maps[e.name]
        num = np.zeros(W.shape[0])
        den = np.zeros(W.shape[0])
        for d in datas:
            if e.to not in d.states or e.from_ not in d.states or d.n <= 0:
                continue
            Z = _perturbation(model, e.to, d.states[e.to])
            F = _features(p, model, e.from_, d.states[e.from_])
            use = (np.abs(F).sum(axis=1) > 0)[:, None] & (Z != 0)
            den += (Z ** 2 * use).sum(axis=0)
            num += ((Z - F @ W.T) ** 2 * use).sum(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            good = (den > 0) & (1 - num / np.where(den > 0, den, 1) >= st.explain)
        out[e.to] = good & _continuous(p, e.to)
    return out


def _fit_places(p: Pipeline, model: _Model, datas: list[_Data], st: Settings) -> None:
    """Where each edge's supported steps sit, in the carried variables, when that is one small place."""
    carried = _carried(p, model, datas, st)
    support = [_evidence(p, model, d, st)[0] for d in datas]
    for e in p.labelled_edges:
        i, j = p.edges[e].from_, p.edges[e].to
        coords = [(o, k) for o in (i, j) for k in np.flatnonzero(carried.get(o, np.zeros(0, dtype=bool)))]
        if not coords:
            continue
        pts, every = [], []
        for d, sup in zip(datas, support):
            if i not in d.states or j not in d.states or e not in sup:
                continue
            X = _coords(p, d, coords)
            pts.append(X[:-1][sup[e]])
            every.append(X)
        if not pts:
            continue
        P = np.concatenate(pts)
        if len(P) < st.min_support:
            continue
        centre = np.median(P, axis=0)
        spread = np.quantile(np.abs(P - centre), 0.9, axis=0)
        keep = spread <= st.place_radius
        if not keep.any():
            continue
        coords = [c for c, k in zip(coords, keep) if k]
        centre = centre[keep]
        inside = np.concatenate([_inside(X[:, keep], centre, st) for X in every])
        if inside.mean() <= st.max_place_share:
            model.places[e] = (coords, centre)


def _coords(p: Pipeline, d: _Data, coords: list[tuple[str, int]]) -> np.ndarray:
    """(n+1, len(coords)) the chosen variables, as fractions of their ranges."""
    return np.column_stack([d.states[o][:, k] / _width(p, o)[k] for o, k in coords])


def _inside(X: np.ndarray, centre: np.ndarray, st: Settings) -> np.ndarray:
    return np.sqrt(((X - centre) ** 2).sum(axis=1)) < st.place_radius


# -- evidence and proposals ----------------------------------------------------------------

def _evidence(p: Pipeline, model: _Model, d: _Data, st: Settings) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per labelled-or-not edge, per transition: supported, and contradicted."""
    support: dict[str, np.ndarray] = {}
    against: dict[str, np.ndarray] = {}
    pending: list[tuple[str, np.ndarray, dict[str, np.ndarray]]] = []
    for j, names in _incoming(p).items():
        if j not in d.states or j not in model.drift or d.n <= 0:
            continue
        names = [n for n in names if p.edges[n].from_ in d.states and n in model.maps]
        if not names:
            continue
        Z = _perturbation(model, j, d.states[j])
        moved = np.abs(Z).sum(axis=1) > 0
        F = {n: _features(p, model, p.edges[n].from_, d.states[p.edges[n].from_]) for n in names}
        share = {n: np.where(np.abs(F[n]).sum(axis=1) > 0, _explained(Z, F[n], model.maps[n]), -np.inf)
                 for n in names}
        first = [n for n in names if not _mutual(p, n)]
        best = _best(first, share, moved, st)
        for n in names:
            support[n] = best == n
            P = F[n] @ model.maps[n].T
            against[n] = ((P ** 2).sum(axis=1) >= 0.25) & ~(_followed(Z, P) >= st.explain)
        pending.append((j, moved & (best == ""), share))
    # Between objects with edges both ways, the driven side is the cause (outward from the robot).
    driven = {o: np.zeros(d.n, dtype=bool) for o in d.states}
    if p.robot in driven:
        driven[p.robot][:] = True
    for n, sup in support.items():
        e = p.edges[n]
        if not _mutual(p, n):
            changed = np.abs(_perturbation(model, e.from_, d.states[e.from_])).sum(axis=1) > 0
            driven[e.to] |= _smooth(sup, against[n], changed, st)
    for j, open_, share in pending:
        mutual = [n for n in share if _mutual(p, n)]
        if not mutual:
            continue
        ok = {n: share[n] >= st.explain for n in mutual}
        for n in mutual:
            i = p.edges[n].from_
            hit = open_ & ok[n] & driven.get(i, np.zeros(d.n, dtype=bool)) & ~driven.get(j, np.zeros(d.n, dtype=bool))
            support[n] = support[n] | hit
    return support, against


def _best(names: list[str], share: dict[str, np.ndarray], moved: np.ndarray, st: Settings) -> np.ndarray:
    out = np.full(len(moved), "", dtype=object)
    if not names:
        return out
    S = np.vstack([share[n] for n in names])
    k = np.argmax(S, axis=0)
    ok = moved & (S.max(axis=0) >= st.explain)
    out[ok] = np.array(names, dtype=object)[k[ok]]
    return out


def _smooth(support: np.ndarray, against: np.ndarray, changed: np.ndarray, st: Settings) -> np.ndarray:
    """Per transition, the status: hysteresis through neutral steps, switching at the predecessor's
    change; then gaps of at most `fill` filled, runs shorter than `min_rows` dropped."""
    n = len(support)
    ev = np.where(support, 1, np.where(against, -1, 0))
    status = np.zeros(n, dtype=bool)
    known = np.flatnonzero(ev != 0)
    if known.size == 0:
        return status
    prev_t, prev_v = -1, False
    for t in known:
        v = ev[t] > 0
        status[t] = v
        lo = prev_t + 1
        if lo < t:
            if v == prev_v:
                status[lo:t] = v
            else:
                ch = np.flatnonzero(changed[lo:t]) + lo
                if v:       # switching on: after the predecessor's last change
                    cut = ch[-1] + 1 if ch.size else t
                else:       # switching off: after its first change
                    cut = ch[0] + 1 if ch.size else t
                status[lo:cut] = prev_v
                status[cut:t] = v
        prev_t, prev_v = t, v
    status[prev_t + 1:] = prev_v
    return _clean(status, st)


def _clean(status: np.ndarray, st: Settings) -> np.ndarray:
    out = status.copy()
    runs = np.flatnonzero(np.diff(np.r_[0, out.astype(np.int8), 0]))
    starts, ends = runs[::2], runs[1::2]
    for k in range(len(starts) - 1):
        if starts[k + 1] - ends[k] <= st.fill:
            out[ends[k]:starts[k + 1]] = True
    runs = np.flatnonzero(np.diff(np.r_[0, out.astype(np.int8), 0]))
    for s, e in zip(runs[::2], runs[1::2]):
        if e - s < st.min_rows:
            out[s:e] = False
    return out


def _propose(p: Pipeline, model: _Model, d: _Data, wanted: list[str], st: Settings) -> dict[str, np.ndarray]:
    """Per wanted edge, the proposed label per grid row (row t+1 speaks for transition t -> t+1)."""
    support, against = _evidence(p, model, d, st)
    out = {}
    for e in wanted:
        rows = np.zeros(d.n + 1, dtype=bool)
        i = p.edges[e].from_
        if e in model.places:
            # The place says where the edge acts, effect seen or not; evidence adds only its own steps.
            coords, centre = model.places[e]
            rows[1:] = _inside(_coords(p, d, coords), centre, st)[:-1] | support.get(e, False)
        elif e in support:
            F = _features(p, model, i, d.states[i])
            changed = np.abs(_perturbation(model, i, d.states[i])).sum(axis=1) > 0
            # A predecessor other than the robot, still and where it started, acts on nothing.
            idle = (np.abs(F).sum(axis=1) == 0) if i != p.robot else np.zeros(d.n, dtype=bool)
            rows[1:] = _smooth(support[e], against[e] | (idle & ~support[e]), changed, st)
        out[e] = rows
    return out

"""Training: equal-split least-squares initialisation, then EM for the multiple-regression HMM (DESIGN.md §1).

M-step for state i, with per-take sums G_n = Σ_t γ_t(i), S_n = Σ_t γ_t(i) o_t (ξ is constant in a take):
    H_i = [Σ_n S_n ξ_nᵀ] [Σ_n G_n ξ_n ξ_nᵀ + λ (Σ_n G_n) I']⁻¹              (ridge λ on non-bias terms)
    U_i = Σ_n Σ_t γ (o − H_i ξ_n)² / Σ_n G_n, floored at var_floor × the global variance
    a_ii = Σ (occupancy − visits) / Σ occupancy    (each visit of a left-to-right state leaves it once)
Durations: per state a Gaussian over the expected frames of each visit, mean regressed on ξ likewise.
"""

from __future__ import annotations

import math
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from ..errors import ModelError
from ..io.corpus import Corpus
from ..motion.features import deltas, fit_representation
from .hmm import ChainBatch, StateParams, e_step, gaussian_constants, viterbi_segments
from .model import Model, regressors, state_means


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; the defaults are the paper's model plus variances, transitions and durations.

    kmeans > 0 refines the equal-split initialisation by up to that many rounds of Viterbi segmental
    k-means (as HTK's HInit) before EM; 0 is the paper's initialisation.
    """

    n_states: int = 3
    iterations: int = 20
    tol: float = 1e-4
    ridge: float = 1e-3
    var_floor: float = 0.01
    regression: bool = True
    update_variances: bool = True
    update_transitions: bool = True
    duration_regression: bool = True
    mode: Literal["isolated", "embedded"] = "isolated"
    representation: Literal["euler", "rotvec"] = "euler"
    kmeans: int = 0


@dataclass(frozen=True, eq=False)
class TrainingChains:
    """Training segments over all frames obs (N, 3D): frames [bounds[g], bounds[g+1]) of take take[g] pass through
    the chain states[chain[g]:chain[g+1]]; where[g] names the segment for error messages; occurrence, per chain
    position, says which occurrence of its primitive in the take it belongs to (0, 1, …; None: all first)."""

    obs: np.ndarray
    bounds: np.ndarray
    take: np.ndarray
    chain: np.ndarray
    states: np.ndarray
    where: tuple[str, ...]
    occurrence: np.ndarray | None = None

    def batch(self) -> ChainBatch:
        """The segments as the kernels take them (hmm.ChainBatch); every chain ends by leaving its last state."""
        return ChainBatch(self.obs, self.bounds, self.take, self.chain, self.states, np.zeros(len(self.take), dtype=np.bool_))


def build_segments(corpus: Corpus, obs: list[np.ndarray], primitives: tuple[str, ...], n_states: int, mode: str) -> TrainingChains:
    """Isolated: one segment per labelled instance through its primitive's states. Embedded: one per take."""
    frames, bounds, take, chain, states, where, occurrence = [], [0], [], [0], [], [], []
    for n, t in enumerate(corpus.takes):
        if not t.segments:
            continue
        seen: dict[str, int] = {}
        occ_of = []
        for s in t.segments:
            occ_of.append(seen.get(s.name, 0))
            seen[s.name] = occ_of[-1] + 1
        instance = iter(occ_of)
        pieces = [(s.start, s.end, [s.name]) for s in t.segments] if mode == "isolated" else [
            (t.segments[0].start, t.segments[-1].end, [s.name for s in t.segments])]
        for start, end, names in pieces:
            frames.append(obs[n][start:end])
            bounds.append(bounds[-1] + end - start)
            take.append(n)
            ids = [primitives.index(p) * n_states + k for p in names for k in range(n_states)]
            states.extend(ids)
            for _ in names:
                occurrence.extend([next(instance)] * n_states)
            chain.append(len(states))
            where.append(f"take {t.name!r}, frames {start}-{end - 1} ({' '.join(names) if len(names) < 4 else 'whole take'})")
    return TrainingChains(np.concatenate(frames), np.array(bounds), np.array(take), np.array(chain), np.array(states), tuple(where),
                    np.array(occurrence))


def equal_split(seg: TrainingChains, n_states: int, mode: str, corpus: Corpus) -> np.ndarray:
    """The chain position of every frame when each labelled instance is split into n_states equal parts."""
    pos = np.zeros(len(seg.obs), dtype=np.int64)
    for g in range(len(seg.take)):
        n = seg.take[g]
        length = seg.bounds[g + 1] - seg.bounds[g]
        if mode == "isolated":
            instances = [(0, length)]
        else:
            first = corpus.takes[n].segments[0].start
            instances = [(s.start - first, s.end - first) for s in corpus.takes[n].segments]
        for i, (a, b) in enumerate(instances):
            for k, part in enumerate(np.array_split(np.arange(a, b), n_states)):
                pos[seg.bounds[g] + part] = i * n_states + k
    return pos


def hard_statistics(seg: TrainingChains, pos: np.ndarray, n_takes: int, n_total: int) -> tuple:
    """G, S1, S2 per (take, state) and frames per chain position from a hard alignment ``pos`` (N,)."""
    frame_seg = np.repeat(np.arange(len(seg.take)), np.diff(seg.bounds))
    chain_pos = seg.chain[frame_seg] + pos
    state = seg.states[chain_pos]
    take = seg.take[frame_seg]
    G = np.zeros((n_takes, n_total))
    S1 = np.zeros((n_takes, n_total, seg.obs.shape[1]))
    S2 = np.zeros_like(S1)
    np.add.at(G, (take, state), 1.0)
    np.add.at(S1, (take, state), seg.obs)
    np.add.at(S2, (take, state), seg.obs**2)
    occ = np.bincount(chain_pos, minlength=len(seg.states)).astype(float)
    return G, S1, S2, occ


def ridge_solve(A: np.ndarray, B: np.ndarray, weight: np.ndarray, ridge: float, what: list[str]) -> np.ndarray:
    """Solve X A_reg = B per state: A (S, k, k) symmetric, B (S, d, k) -> X (S, d, k), A_reg = A + ridge·weight·I'
    (not the bias). A_reg whose condition number exceeds 1e12 is refused with the name of its state."""
    k = A.shape[1]
    reg = A.copy()
    idx = np.arange(1, k)
    reg[:, idx, idx] += ridge * weight[:, None]
    if k > 1:
        finite = np.isfinite(reg).all(axis=(1, 2))
        eig = np.linalg.eigvalsh(np.where(finite[:, None, None], reg, 1.0))  # ascending, per state
        bad = np.flatnonzero(~finite | (eig[:, 0] <= 1e-12 * np.abs(eig[:, -1])))
        if bad.size:
            raise ModelError(
                f"the regression for {what[bad[0]]} is singular: too few takes with distinct factors for "
                f"{k - 1} factors (it needs at least {k}); use `ridge` (e.g. 0.1) or the plain HMM (`no_regression`)"
            )
    return B @ np.linalg.inv(reg)


@dataclass(frozen=True, eq=False)
class Fit:
    """EM's result: H (S, 3D, k), var (S, 3D), stay (S,), expected frames per chain position occ, log-likelihoods."""

    H: np.ndarray
    var: np.ndarray
    stay: np.ndarray
    occ: np.ndarray
    history: list[float]


def fit(seg: TrainingChains, xi: np.ndarray, init_pos: np.ndarray, n_total: int, cfg: TrainConfig, floor: np.ndarray,
        state_names: list[str], progress: Callable[[int, float], None] | None = None) -> Fit:
    """Initialise from the hard alignment ``init_pos`` (then optional segmental k-means), then EM (module docstring)."""
    n_takes, k = xi.shape
    visits = np.bincount(seg.states, minlength=n_total).astype(float)
    batch = seg.batch()
    XX = np.einsum("nk,nl->nkl", xi, xi)

    def m_step(G, S1, S2, occ, var_old=None, stay_old=None):
        g_state = G.sum(axis=0)
        empty = np.flatnonzero(g_state < 1e-6)
        if empty.size:
            raise ModelError(f"{state_names[empty[0]]} receives no frames; check its labels or use fewer `n_states`")
        A = np.einsum("ns,nkl->skl", G, XX)  # Σ_n G_n ξ_n ξ_nᵀ (S, k, k)
        B = (xi.T @ S1.reshape(n_takes, -1)).reshape(k, n_total, -1).transpose(1, 2, 0)  # Σ_n S_n ξ_nᵀ (S, 3D, k)
        H = ridge_solve(A, B, g_state, cfg.ridge, state_names)
        var = var_old
        if cfg.update_variances or var_old is None:
            # Σ_n Σ_t γ (o − H ξ_n)² expanded: Σ S2 − 2 Σ_k H B + Σ_kl H A H, with no (n, S, 3D) temporaries
            sq = S2.sum(axis=0) - 2.0 * np.einsum("sdk,sdk->sd", H, B) + np.einsum("sdk,sdk->sd", H @ A, H)
            var = np.maximum(sq / g_state[:, None], floor)
        stay = stay_old
        if cfg.update_transitions or stay_old is None:
            occ_state = np.bincount(seg.states, weights=occ, minlength=n_total)
            stay = np.clip((occ_state - visits) / np.maximum(occ_state, 1e-12), 0.0, 0.999)
        return H, var, stay

    def params(H, var, stay) -> StateParams:
        with np.errstate(divide="ignore"):  # a_ii = 0 gives log a_ii = −inf: that state is left at once
            return StateParams(state_means(H, xi), 1.0 / var, gaussian_constants(var), np.log(stay), np.log1p(-stay))

    pos = init_pos
    stats = hard_statistics(seg, pos, n_takes, n_total)
    H, var, stay = m_step(*stats)
    occ = stats[3]
    for _ in range(cfg.kmeans):
        new_pos, _scores = viterbi_segments(batch, params(H, var, stay))
        if np.array_equal(new_pos, pos):
            break
        pos = new_pos
        stats = hard_statistics(seg, pos, n_takes, n_total)
        H, var, stay = m_step(*stats)
        occ = stats[3]
    history: list[float] = []
    for it in range(cfg.iterations):
        G, S1, S2, occ, ll = e_step(batch, params(H, var, stay), cfg.update_variances)
        bad = np.flatnonzero(~np.isfinite(ll))
        if bad.size:
            raise ModelError(f"{seg.where[bad[0]]}: no state path fits the frames (too short for its states, or the "
                             "model assigns them zero probability)")
        total = float(ll.sum())
        if history and total < history[-1] - 1e-6 * abs(history[-1]):
            warnings.warn(f"EM iteration {it + 1}: log-likelihood decreased from {history[-1]:.3f} to {total:.3f}", stacklevel=2)
        history.append(total)
        if progress:
            progress(it + 1, total)
        if len(history) > 1 and total - history[-2] < cfg.tol * len(seg.obs):
            break
        H, var, stay = m_step(G, S1, S2, occ, var, stay)
    return Fit(H, var, stay, occ, history)


def regress_durations(d: np.ndarray, X: np.ndarray, ridge: float, what: str) -> tuple[np.ndarray, float]:
    """Duration-mean coefficients (k,) regressed on ξ rows X (n, k) with a ridge on the non-bias terms (at least
    1e-6, as there is one sample per visit), and the residual variance (at least ¼ frame²)."""
    coef = ridge_solve((X.T @ X)[None], (X.T @ d)[None, None], np.array([float(len(d))]), max(ridge, 1e-6), [what])[0, 0]
    return coef, max(float(np.mean((d - X @ coef) ** 2)), 0.25)


@dataclass(frozen=True, eq=False)
class Durations:
    """State-duration Gaussians: pooled per state (H (S_total, k), var (S_total,)), and for primitives that occur more
    than once in a take, per occurrence: contexts ('stay#0', 'stay#1', …), ctx_H (C, S, k), ctx_var (C, S)."""

    H: np.ndarray
    var: np.ndarray
    contexts: tuple[str, ...]
    ctx_H: np.ndarray
    ctx_var: np.ndarray


def fit_durations(seg: TrainingChains, occ: np.ndarray, xi: np.ndarray, n_total: int, cfg: TrainConfig,
                  primitives: tuple[str, ...] = ()) -> Durations:
    """Per state a duration Gaussian over its visits' expected frames, mean regressed on ξ (or on [1]).

    A primitive that appears twice in a take (``stay`` opens and closes a catch-and-throw) gets a model per
    occurrence too: pooled, the opening stay would inherit half the closing one's length.
    """
    take_of_pos = np.repeat(seg.take, np.diff(seg.chain))
    k = xi.shape[1]
    dxi = xi if cfg.duration_regression else xi[:, :1]
    H = np.zeros((n_total, k))
    var = np.ones(n_total)
    for s in range(n_total):
        rows = np.flatnonzero(seg.states == s)
        coef, var[s] = regress_durations(occ[rows], dxi[take_of_pos[rows]], cfg.ridge, f"the duration of state {s}")
        H[s, : len(coef)] = coef
    S = cfg.n_states
    contexts, ctx_H, ctx_var = [], [], []
    occurrence = seg.occurrence if seg.occurrence is not None else np.zeros(len(seg.states), dtype=int)
    for p, name in enumerate(primitives):
        mine = (seg.states // S) == p
        if not mine.any() or occurrence[mine].max() == 0:
            continue
        for j in range(int(occurrence[mine].max()) + 1):
            h, v = np.zeros((S, k)), np.ones(S)
            for kk in range(S):
                rows = np.flatnonzero((seg.states == p * S + kk) & (occurrence == j))
                if len(rows) < 3:
                    break
                coef, v[kk] = regress_durations(occ[rows], dxi[take_of_pos[rows]], cfg.ridge, f"the duration of {name}#{j}")
                h[kk, : len(coef)] = coef
            else:
                contexts.append(f"{name}#{j}")
                ctx_H.append(h)
                ctx_var.append(v)
    return Durations(H, var, tuple(contexts), np.array(ctx_H).reshape(-1, S, k), np.array(ctx_var).reshape(-1, S))


def warn_euler_jumps(corpus: Corpus, statics: list[np.ndarray], names: list[str], limit: float = 60.0) -> None:
    """Warn where an unwrapped Euler angle still jumps by more than ``limit`` degrees between frames (gimbal lock)."""
    for t, c in zip(corpus.takes, statics):
        jumps = np.abs(np.diff(c[:, :-3], axis=0))
        if jumps.size and jumps.max() > limit:
            f, k = np.unravel_index(int(np.argmax(jumps)), jumps.shape)
            warnings.warn(f"take {t.name!r}: {names[k]} jumps by {jumps[f, k]:.0f}° between frames {f} and {f + 1} "
                          "(near gimbal lock?); `representation` rotvec avoids this", stacklevel=3)


def check_magnitudes(corpus: Corpus, statics: list[np.ndarray], names: list[str], limit: float = 1e9) -> None:
    """ModelError naming the take, frame and column of a feature value too large to train on (|x| > ``limit``:
    its square overflows the moments)."""
    for t, c in zip(corpus.takes, statics):
        big = ~(np.abs(c) <= limit)
        if big.any():
            f, k = map(int, np.argwhere(big)[0])
            raise ModelError(f"{t.bvh_path}: frame {f}: {names[k]} = {c[f, k]:.3g} is too large to train on (|value| > {limit:g})")


def warn_rare_primitives(corpus: Corpus, labelled: list) -> None:
    """Without a ``primitives`` list in corpus.toml, warn of a primitive labelled in one take only while others
    are in three or more: most often a typo in that take's labels, which would train a primitive of its own."""
    if "primitives" in corpus.meta or len(labelled) < 3:
        return
    counts = Counter(p for t in labelled for p in set(t.sequence))
    if max(counts.values()) < 3:
        return
    for p, n in counts.items():
        if n == 1:
            take = next(t for t in labelled if p in t.sequence)
            warnings.warn(f"primitive {p!r} is labelled in take {take.name!r} only, of {len(labelled)} labelled takes "
                          f"({take.lab_path}: a typo?); list the primitives in corpus.toml to make this an error", stacklevel=3)


def train(corpus: Corpus, config: TrainConfig = TrainConfig(), progress: Callable[[int, float], None] | None = None) -> Model:
    """Train a multiple-regression HMM on a labelled corpus (module docstring: the EM equations).

    Parameters
    ----------
    corpus : Corpus
        Labelled takes; every column of takes.csv after ``labels`` is a factor.
    config : TrainConfig
        States per primitive, EM iterations, ridge, variance floor, mode, representation, …
    progress : callable, optional
        ``progress(iteration, log_likelihood)`` after every E-step.

    Returns
    -------
    Model
        H (S, 3D, m+1), variances (S, 3D), transitions and duration models; S = primitives × states.
    """
    cfg = config
    if cfg.mode not in ("isolated", "embedded"):
        raise ModelError(f"unknown training mode {cfg.mode!r}; expected 'isolated' or 'embedded'")
    if cfg.n_states < 1:
        raise ModelError(f"`n_states` must be at least 1, got {cfg.n_states}")
    for name, value in (("`iterations`", cfg.iterations), ("`kmeans`", cfg.kmeans)):
        if value < 0:
            raise ModelError(f"{name} must be 0 or more, got {value}")
    if not (math.isfinite(cfg.ridge) and cfg.ridge >= 0 and 0 <= cfg.var_floor < 1):
        raise ModelError(f"`ridge` must be a finite number ≥ 0 and `var_floor` in [0, 1); got {cfg.ridge} and {cfg.var_floor}")
    if math.isnan(cfg.tol):
        raise ModelError("`tol` must be a number (negative: run every iteration), got nan")
    labelled = [t for t in corpus.takes if t.segments]
    if not labelled:
        raise ModelError(f"{corpus.root}: no labelled takes to train on (label them, or use `mrhmm align`)")
    primitives = corpus.primitives
    S = cfg.n_states
    n_total = len(primitives) * S
    state_names = [f"state {k + 1} of {p!r}" for p in primitives for k in range(S)]
    for t in labelled:
        for s in t.segments:
            if s.length < S:
                raise ModelError(f"take {t.name!r}: primitive {s.name!r} at frames {s.start}-{s.end - 1} has {s.length} frames; "
                                 f"a {S}-state model needs at least {S} (fix the labels or use fewer `n_states`)")
    rep = fit_representation(cfg.representation, [t.motion for t in corpus.takes])
    statics = [rep.encode(t.motion) for t in corpus.takes]
    check_magnitudes(corpus, statics, rep.column_names())
    warn_rare_primitives(corpus, labelled)
    if rep.kind == "euler":
        warn_euler_jumps(corpus, statics, rep.column_names())
    obs = [deltas(c) for c in statics]
    f = corpus.factors
    m = f.shape[1]
    mean_f = f.mean(axis=0) if m else np.zeros(0)
    scale_f = f.std(axis=0) if m else np.zeros(0)
    scale_f = np.where(scale_f > 1e-12, scale_f, 1.0)
    xi = regressors(f, mean_f, scale_f, cfg.regression and m > 0)
    seg = build_segments(corpus, obs, primitives, S, cfg.mode)
    floor = cfg.var_floor * np.concatenate(obs).var(axis=0) + 1e-8
    result = fit(seg, xi, equal_split(seg, S, cfg.mode, corpus), n_total, cfg, floor, state_names, progress)
    dur = fit_durations(seg, result.occ, xi, n_total, cfg, primitives)
    settings = {**asdict(cfg), "unit_cm": float(corpus.meta.get("unit_cm", 1.0)), "factor_units": list(corpus.factor_units)}
    return Model(
        primitives=primitives, n_states=S, H=result.H, var=result.var, stay=result.stay, dur_H=dur.H, dur_var=dur.var,
        dur_contexts=dur.contexts, dur_ctx_H=dur.ctx_H, dur_ctx_var=dur.ctx_var,
        factor_names=corpus.factor_names, factor_mean=mean_f, factor_scale=scale_f, train_factors=f,
        representation=rep, frame_time=corpus.frame_time,
        sequences=dict(Counter(" ".join(t.sequence) for t in labelled)), settings=settings,
        log_likelihood=np.array(result.history),
    )

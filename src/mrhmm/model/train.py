"""Training: equal-split least-squares initialisation, then EM for the multiple-regression HMM (DESIGN.md §1).

M-step for state i, with per-take sums G_n = Σ_t γ_t(i), S_n = Σ_t γ_t(i) o_t (ξ is constant in a take):
    H_i = [Σ_n S_n ξ_nᵀ] [Σ_n G_n ξ_n ξ_nᵀ + λ (Σ_n G_n) I']⁻¹              (ridge λ on non-bias terms)
    U_i = Σ_n Σ_t γ (o − H_i ξ_n)² / Σ_n G_n, floored at var_floor × the global variance
    a_ii = Σ (occupancy − visits) / Σ occupancy    (each visit of a left-to-right state leaves it once)
Durations: per state a Gaussian over the expected frames of each visit, mean regressed on ξ likewise.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np

from ..errors import ModelError
from ..io.corpus import Corpus
from ..motion.features import Representation, fit_representation
from .hmm import ChainBatch, StateParams, e_step, gaussian_constants, viterbi_segments
from .model import Model, regressors, state_means
from .store import FeatureStore, mean_rotations, prepare, rotation_moments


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


class Stats(NamedTuple):
    """Sufficient statistics of a set of takes, summed over them (the M-step needs nothing else):

    g (S,) = Σ_n G_n;  A (S, k, k) = Σ_n G_n ξ_n ξ_nᵀ;  B (S, 3D, k) = Σ_n S_n ξ_nᵀ;  Q (S, 3D) = Σ_n Σ_t γ o²;
    occ, ll: (offset, values) pieces of the expected frames per chain position and of the log-likelihood per
    segment, at their offsets in the corpus-wide layout; align: (offset, digest) of hard alignments (k-means).
    Sizes are O(model) plus the per-segment pieces, whatever the number of frames.
    """

    g: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    occ: tuple[tuple[int, np.ndarray], ...]
    ll: tuple[tuple[int, np.ndarray], ...]
    align: tuple[tuple[int, str], ...] = ()


def take_statistics(G: np.ndarray, S1: np.ndarray, S2: np.ndarray, xi: np.ndarray, occ: np.ndarray, ll: np.ndarray,
                    chain0: int = 0, seg0: int = 0, align: tuple[tuple[int, str], ...] = ()) -> Stats:
    """Stats from per-take sums G (n, S), S1 and S2 (n, S, 3D) of takes with regressors xi (n, k)."""
    n, k = xi.shape
    A = np.einsum("ns,nkl->skl", G, np.einsum("nk,nl->nkl", xi, xi))  # Σ_n G_n ξ_n ξ_nᵀ (S, k, k)
    B = (xi.T @ S1.reshape(n, -1)).reshape(k, G.shape[1], -1).transpose(1, 2, 0)  # Σ_n S_n ξ_nᵀ (S, 3D, k)
    return Stats(G.sum(axis=0), A, B, S2.sum(axis=0), ((chain0, occ),), ((seg0, ll),), align)


def add_stats(a: Stats, b: Stats) -> Stats:
    """The statistics of two disjoint sets of takes together."""
    return Stats(a.g + b.g, a.A + b.A, a.B + b.B, a.Q + b.Q, a.occ + b.occ, a.ll + b.ll, a.align + b.align)


def tree_sum(parts: Iterable[Stats]) -> Stats:
    """Pairwise sum in a fixed tree ((0+1)+(2+3))+…, streaming (one partial sum per level is kept); Dask's
    reduction (``model.distributed.tree_reduce``) builds the same tree, so the two differ only where the chunks'
    own arithmetic rounds differently in another process (BLAS threads): ~1e-12 relative in the models."""
    stack: list[tuple[int, Stats]] = []  # (level, partial sum of 2^level parts)
    for p in parts:
        level = 0
        while stack and stack[-1][0] == level:
            p = add_stats(stack.pop()[1], p)
            level += 1
        stack.append((level, p))
    if not stack:
        raise ModelError("no takes to train on")
    total = stack.pop()[1]
    while stack:
        total = add_stats(stack.pop()[1], total)
    return total


def pieces(parts: tuple[tuple[int, np.ndarray], ...]) -> np.ndarray:
    """The pieces of Stats.occ or Stats.ll in layout order, as one array."""
    return np.concatenate([v for _, v in sorted(parts, key=lambda p: p[0])])


def alignment_digest(pos: np.ndarray) -> str:
    return hashlib.blake2b(np.ascontiguousarray(pos, dtype=np.int64).tobytes(), digest_size=16).hexdigest()


def state_params(H: np.ndarray, var: np.ndarray, stay: np.ndarray, xi: np.ndarray) -> StateParams:
    """The kernels' StateParams of a model (H, var, stay) for takes with regressors xi."""
    with np.errstate(divide="ignore"):  # a_ii = 0 gives log a_ii = −inf: that state is left at once
        return StateParams(state_means(H, xi), 1.0 / var, gaussian_constants(var), np.log(stay), np.log1p(-stay))


def chains_statistics(seg: TrainingChains, xi: np.ndarray, n_total: int, step: str, model: tuple | None, want_sq: bool,
                      init_pos: np.ndarray | None = None, chain0: int = 0, seg0: int = 0) -> Stats:
    """One pass over some takes' chains: ``step`` 'hard' (statistics of the alignment ``init_pos``), 'viterbi'
    (realign with ``model`` = (H, var, stay), then hard statistics) or 'em' (the E-step, soft statistics)."""
    n = xi.shape[0]
    if step == "em":
        G, S1, S2, occ, ll = e_step(seg.batch(), state_params(*model, xi), want_sq)
        return take_statistics(G, S1, S2, xi, occ, ll, chain0, seg0)
    pos = init_pos if step == "hard" else viterbi_segments(seg.batch(), state_params(*model, xi))[0]
    G, S1, S2, occ = hard_statistics(seg, pos, n, n_total)
    return take_statistics(G, S1, S2, xi, occ, np.zeros(len(seg.take)), chain0, seg0, ((seg0, alignment_digest(pos)),))


#: A pass over the corpus: step, model (H, var, stay) or None, want_sq -> the summed Stats.
Pass = Callable[[str, "tuple | None", bool], Stats]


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
    """Initialise from the hard alignment ``init_pos`` (then optional segmental k-means), then EM (module docstring),
    all takes in memory at once (``train`` streams them in chunks through ``run_em``)."""

    def one_pass(step: str, model: tuple | None, want_sq: bool) -> Stats:
        return chains_statistics(seg, xi, n_total, step, model, want_sq, init_pos)

    return run_em(one_pass, seg.states, seg.where, int(seg.bounds[-1]), n_total, cfg, floor, state_names, progress)


def run_em(one_pass: Pass, chain_states: np.ndarray, where: tuple[str, ...], n_frames: int, n_total: int, cfg: TrainConfig,
           floor: np.ndarray, state_names: list[str], progress: Callable[[int, float], None] | None = None) -> Fit:
    """Hard-alignment initialisation, optional segmental k-means, then EM, with every pass over the takes done by
    ``one_pass`` (in memory, streamed in chunks, or on a Dask cluster: the M-step here sees only the Stats sums).

    chain_states (C,): the state of every chain position of the corpus-wide layout; where (G,) names the segments.
    """
    visits = np.bincount(chain_states, minlength=n_total).astype(float)

    def m_step(st: Stats, var_old=None, stay_old=None):
        g_state, A, B = st.g, st.A, st.B
        empty = np.flatnonzero(g_state < 1e-6)
        if empty.size:
            raise ModelError(f"{state_names[empty[0]]} receives no frames; check its labels or use fewer `n_states`")
        H = ridge_solve(A, B, g_state, cfg.ridge, state_names)
        var = var_old
        if cfg.update_variances or var_old is None:
            # Σ_n Σ_t γ (o − H ξ_n)² expanded: Σ S2 − 2 Σ_k H B + Σ_kl H A H, with no (n, S, 3D) temporaries
            sq = st.Q - 2.0 * np.einsum("sdk,sdk->sd", H, B) + np.einsum("sdk,sdk->sd", H @ A, H)
            var = np.maximum(sq / g_state[:, None], floor)
        stay = stay_old
        if cfg.update_transitions or stay_old is None:
            occ_state = np.bincount(chain_states, weights=pieces(st.occ), minlength=n_total)
            stay = np.clip((occ_state - visits) / np.maximum(occ_state, 1e-12), 0.0, 0.999)
        return H, var, stay

    stats = one_pass("hard", None, True)
    H, var, stay = m_step(stats)
    occ = pieces(stats.occ)
    for _ in range(cfg.kmeans):
        new = one_pass("viterbi", (H, var, stay), True)
        if sorted(new.align) == sorted(stats.align):
            break
        stats = new
        H, var, stay = m_step(stats)
        occ = pieces(stats.occ)
    history: list[float] = []
    for it in range(cfg.iterations):
        stats = one_pass("em", (H, var, stay), cfg.update_variances)
        ll, occ = pieces(stats.ll), pieces(stats.occ)
        bad = np.flatnonzero(~np.isfinite(ll))
        if bad.size:
            raise ModelError(f"{where[bad[0]]}: no state path fits the frames (too short for its states, or the "
                             "model assigns them zero probability)")
        total = float(ll.sum())
        if history and total < history[-1] - 1e-6 * abs(history[-1]):
            warnings.warn(f"EM iteration {it + 1}: log-likelihood decreased from {history[-1]:.3f} to {total:.3f}", stacklevel=2)
        history.append(total)
        if progress:
            progress(it + 1, total)
        if len(history) > 1 and total - history[-2] < cfg.tol * n_frames:
            break
        H, var, stay = m_step(stats, var, stay)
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


def euler_jump_warnings(corpus: Corpus, jumps: list[tuple[float, int, int]], names: list[str], limit: float = 60.0) -> list[str]:
    """Where an unwrapped Euler angle still jumps by more than ``limit`` degrees between frames (gimbal lock), from
    each take's largest jump (degrees, frame, column)."""
    out = []
    for t, (value, f, k) in zip(corpus.takes, jumps):
        if value > limit:
            out.append(f"take {t.name!r}: {names[k]} jumps by {value:.0f}° between frames {f} and {f + 1} "
                       "(near gimbal lock?); `representation` rotvec avoids this")
    return out


def warn_euler_jumps(corpus: Corpus, statics: list[np.ndarray], names: list[str], limit: float = 60.0) -> None:
    """Warn where an unwrapped Euler angle still jumps by more than ``limit`` degrees between frames (gimbal lock)."""
    from .stream import summarise

    for text in euler_jump_warnings(corpus, [summarise(c).jump for c in statics], names, limit):
        warnings.warn(text, stacklevel=3)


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


def train(corpus: Corpus, config: TrainConfig = TrainConfig(), progress: Callable[[int, float], None] | None = None, *,
          client=None, feature_store: FeatureStore | str | Path | None = None, joints: tuple[str, ...] | None = None,
          chunk_frames: int = 1 << 16, feature_progress: Callable[[int, int], None] | None = None) -> Model:
    """Train a multiple-regression HMM on a labelled corpus (module docstring: the EM equations).

    Parameters
    ----------
    corpus : Corpus
        Labelled takes; every column of takes.csv after ``labels`` is a factor. Loaded with ``motions=False``, its
        takes are read one at a time through the feature store.
    config : TrainConfig
        States per primitive, EM iterations, ridge, variance floor, mode, representation, …
    progress : callable, optional
        ``progress(iteration, log_likelihood)`` after every E-step.
    client : dask.distributed.Client, optional
        Run the E-steps (and the features) on its workers.
    feature_store : FeatureStore or path, optional
        Where each take's features are cached.
    joints : tuple of str, optional
        Train on these joints only.
    chunk_frames : int
        Frames per chunk of takes in the streamed E-step.
    feature_progress : callable, optional
        ``feature_progress(done, total)`` as the takes' features are ready.

    Returns
    -------
    Model
        H (S, 3D, m+1), variances (S, 3D), transitions and duration models; S = primitives × states.

    Notes
    -----
    The E-step streams over chunks of about ``chunk_frames`` frames of consecutive takes and sums their sufficient
    statistics (``Stats``), so memory is O(chunk + model); the result does not depend on the chunking beyond rounding.
    client: a ``dask.distributed.Client``: the chunks' E-steps (and the features) are computed on its workers and
    the statistics tree-reduced there; the model is the same as in-process (``tree_sum``).
    feature_store: where each take's features are cached (``model.store``); default: none for a corpus held in
    memory, ``CORPUS/.mrhmm/features`` for one loaded with ``Corpus.load(..., motions=False)``.
    joints: train on these joints only (the others folded in, ``Motion.select_joints``).
    feature_progress(done, total) is called as the takes' features are ready.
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
    if chunk_frames < 1:
        raise ModelError(f"`chunk_frames` must be at least 1, got {chunk_frames}")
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
    warn_rare_primitives(corpus, labelled)
    from . import stream

    store = None if feature_store is None and all(t.motion.has_values for t in corpus.takes) else (
        feature_store if isinstance(feature_store, FeatureStore) else
        FeatureStore(Path(feature_store)) if feature_store is not None else FeatureStore.beside(corpus.root))
    f = corpus.factors
    m = f.shape[1]
    mean_f = f.mean(axis=0) if m else np.zeros(0)
    scale_f = f.std(axis=0) if m else np.zeros(0)
    scale_f = np.where(scale_f > 1e-12, scale_f, 1.0)
    xi = regressors(f, mean_f, scale_f, cfg.regression and m > 0)
    layout = build_segments(corpus, [np.zeros((t.motion.n_frames, 0)) for t in corpus.takes], primitives, S, cfg.mode)
    first = prepare(corpus.takes[0].load_motion(), joints)
    rep, statics = None, None
    if store is None:  # the corpus is in memory: so are its features
        motions = [prepare(t.load_motion(), joints) for t in corpus.takes]
        rep = fit_representation(cfg.representation, [first]) if cfg.representation == "euler" else Representation(
            "rotvec", first.skeleton, mean_rotations(sum(rotation_moments(mo) for mo in motions)))
        statics = [rep.encode(mo) for mo in motions]
    chunks = stream.make_chunks(corpus, layout, xi, cfg, chunk_frames, statics)
    rep, chunks, summaries, jumps = stream.prepared_chunks(len(corpus.takes), chunks, rep, cfg.representation, first, joints, store,
                                                           client, feature_progress)
    if rep.kind == "euler":
        for text in euler_jump_warnings(corpus, jumps, rep.column_names()):
            warnings.warn(text, stacklevel=2)
    whole = stream.merge_summaries(summaries)
    floor = cfg.var_floor * whole.m2 / max(whole.n, 1) + 1e-8
    if client is None:
        def one_pass(step: str, model: tuple | None, want_sq: bool) -> Stats:
            return tree_sum(stream.chunk_statistics(c, step, model, want_sq) for c in chunks)
    else:
        from .distributed import ChunkPass

        one_pass = ChunkPass(client, chunks)
    result = run_em(one_pass, layout.states, layout.where, int(layout.bounds[-1]), n_total, cfg, floor, state_names, progress)
    dur = fit_durations(layout, result.occ, xi, n_total, cfg, primitives)
    settings = {**asdict(cfg), "unit_cm": float(corpus.meta.get("unit_cm", 1.0))}
    return Model(
        primitives=primitives, n_states=S, H=result.H, var=result.var, stay=result.stay, dur_H=dur.H, dur_var=dur.var,
        dur_contexts=dur.contexts, dur_ctx_H=dur.ctx_H, dur_ctx_var=dur.ctx_var,
        factor_names=corpus.factor_names, factor_mean=mean_f, factor_scale=scale_f, train_factors=f,
        representation=rep, frame_time=corpus.frame_time,
        sequences=dict(Counter(" ".join(t.sequence) for t in labelled)), settings=settings,
        log_likelihood=np.array(result.history),
        static_range=np.stack([whole.lo, whole.hi]),
    )

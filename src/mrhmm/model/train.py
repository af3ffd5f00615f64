"""Training: equal-split least-squares initialisation, then EM for the multiple-regression HMM (DESIGN.md §1).

M-step for state i, with per-take sums G_n = Σ_t γ_t(i), S_n = Σ_t γ_t(i) o_t (ξ is constant in a take):
    H_i = [Σ_n S_n ξ_nᵀ] [Σ_n G_n ξ_n ξ_nᵀ + (Σ_n G_n) P]⁻¹                (P = λ I' for the paper's linear basis:
                                                                           ridge λ on non-bias terms; basis.Basis.penalty)
    U_i = Σ_n Σ_t γ (o − H_i ξ_n)² / Σ_n G_n, floored at var_floor × the global variance
    a_ii = Σ (occupancy − visits) / Σ occupancy    (each visit of a left-to-right state leaves it once)
Durations: per state a Gaussian over the expected frames of each visit, mean regressed on ξ likewise.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import warnings
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np
from scipy.linalg.lapack import dtrtri
from scipy.sparse import csr_matrix

from ..errors import ModelError
from ..io.corpus import Corpus
from ..motion.features import Representation, deltas, fit_representation
from .basis import KINDS, Basis
from .hmm import ChainBatch, StateParams, e_step, e_step_sums, gaussian_constants, viterbi_segments
from .lengthscales import LengthScales, fit_lengthscales
from .model import Model, state_means
from .store import FeatureStore, mean_rotations, prepare_motion, rotation_moments

#: the leave-one-take-out search of basis, ridges and states runs on at most this many takes (evenly spaced; every take
#: of it in memory): the choice of a handful of settings needs no more, its cost grows with the takes (about 0.25 s a
#: take for the default grid here), and a 10⁶-frame corpus would not fit
SEARCH_TAKES = 40


@dataclass(frozen=True)
class TrainConfig:
    """Training settings: the regression basis and its ridges chosen by leave-one-take-out (basis='auto'), 3 states
    per primitive as in the paper, plus variances, transitions and durations; the paper's model is ``paper()``.

    On three simulated corpora 'auto' picks the radial basis with per-factor widths, which generalised to unseen balls
    with 25–34 % lower joint error than the paper's linear one at a jerk within 1.2× the performer's. The state counts
    stay 3 by default: the finer per-primitive counts (one state per 3 frames) gained 0.02–0.07 cm and made the motion
    jerkier (1.3–1.5×); n_states=None, under the one-standard-error rule of the search, keeps 3 on those corpora.

    n_states: an int forces that many states on every primitive (3 is the paper's); a tuple gives one count per
    primitive (in the corpus' primitive order); None chooses per-primitive counts from the primitives' typical
    lengths by leave-one-take-out. basis: 'linear' (the paper's ξ = [1, z]), 'quadratic', 'rbf' or 'auto' (chosen with
    its ridges). ridge: on the linear terms (relative to occupancy); ridge_nonlinear: on the quadratic or radial terms;
    None: chosen with the basis under 'auto' (for rbf: the marginal likelihood's σ²/(s² N) or a multiple of it,
    ``select.ML_SCALES``), else 1e-3 and (quadratic) 0.1 or (rbf) the marginal likelihood's (``lengthscales``). rbf_width: the radial widths as a multiple of the per-factor length scales that
    maximise a GP's marginal likelihood of the takes; None: chosen under 'auto', else 1.
    kmeans > 0 refines the equal-split initialisation by up to that many rounds of Viterbi segmental
    k-means (as HTK's HInit) before EM; 0 is the paper's initialisation.
    """

    n_states: int | tuple[int, ...] | None = 3
    iterations: int = 20
    tol: float = 1e-4
    ridge: float | None = None
    var_floor: float = 0.01
    regression: bool = True
    update_variances: bool = True
    update_transitions: bool = True
    duration_regression: bool = True
    mode: Literal["isolated", "embedded"] = "isolated"
    representation: Literal["euler", "rotvec"] = "euler"
    kmeans: int = 0
    basis: str = "auto"
    ridge_nonlinear: float | None = None
    rbf_width: float | None = None

    def __post_init__(self) -> None:
        """Each setting checked by type and range, naming it (ModelError), and numpy's scalars made Python's: a typo
        such as representation='Euler' trained rotation vectors, n_states=np.int64(2) and iterations='5' were
        internal errors (the third adversarial pass of 2026-12-24). What depends on the corpus is ``_check``'s."""
        def whole(name: str, v, least: int):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < least:
                raise ModelError(f"`{name}` must be a whole number ≥ {least}, got {v!r}")
            return int(v)

        def real(name: str, v, rule: str, ok, optional: bool = False):
            if v is None and optional:
                return None
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)) or not ok(float(v)):
                raise ModelError(f"`{name}` must be {rule}, got {v!r}")
            return float(v)

        n = self.n_states
        if n is not None:
            if isinstance(n, (tuple, list, np.ndarray)) and not isinstance(n, str):
                n = tuple(whole("n_states", c, 1) for c in np.asarray(n, dtype=object).ravel())
                if not n:
                    raise ModelError("`n_states` gives no counts: one per primitive, an int for all, or None to choose them")
            else:
                n = whole("n_states", n, 1)
        values = {
            "n_states": n,
            "iterations": whole("iterations", self.iterations, 0),
            "kmeans": whole("kmeans", self.kmeans, 0),
            "tol": real("tol", self.tol, "a number (negative: run every iteration)", lambda v: not math.isnan(v)),
            "ridge": real("ridge", self.ridge, "a finite number ≥ 0 or None", lambda v: math.isfinite(v) and v >= 0, True),
            "ridge_nonlinear": real("ridge_nonlinear", self.ridge_nonlinear, "a finite number ≥ 0 or None",
                                    lambda v: math.isfinite(v) and v >= 0, True),
            "rbf_width": real("rbf_width", self.rbf_width, "a finite number > 0 or None", lambda v: math.isfinite(v) and v > 0, True),
            "var_floor": real("var_floor", self.var_floor, "a number in [0, 1)", lambda v: 0 <= v < 1),
        }
        for name in ("regression", "update_variances", "update_transitions", "duration_regression"):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                raise ModelError(f"`{name}` must be True or False, got {v!r}")
            values[name] = bool(v)
        for name, allowed in (("mode", ("isolated", "embedded")), ("representation", ("euler", "rotvec")),
                              ("basis", ("auto",) + KINDS)):
            v = getattr(self, name)
            if not isinstance(v, str) or v not in allowed:
                raise ModelError(f"unknown `{name}` {v!r}; expected {', '.join(repr(a) for a in allowed)}")
        for name, v in values.items():
            object.__setattr__(self, name, v)

    def plain(self, n_states: int | tuple[int, ...] | None = None) -> TrainConfig:
        """The plain HMM of the same training (the baseline `train` stores beside a model): no regression, the
        regression's settings left at their defaults (they would do nothing), ``n_states`` as given (the model's)."""
        from dataclasses import replace

        return replace(self, regression=False, n_states=self.n_states if n_states is None else n_states, basis="auto",
                       ridge=None, ridge_nonlinear=None, rbf_width=None)

    def paper(self) -> TrainConfig:
        """The paper's model as mrhmm ≤ 0.1 trained it: linear basis, 3 states per primitive, ridge 1e-3."""
        from dataclasses import replace

        return replace(self, n_states=3, basis="linear", ridge=1e-3)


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


def build_segments(corpus: Corpus, obs: list[np.ndarray], primitives: tuple[str, ...], counts: tuple[int, ...],
                   mode: str) -> TrainingChains:
    """Isolated: one segment per labelled instance through its primitive's states. Embedded: one per take.
    Primitive p has counts[p] states, numbered from sum(counts[:p])."""
    first = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    count = dict(zip(primitives, counts))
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
            ids = [int(first[primitives.index(p)]) + k for p in names for k in range(count[p])]
            states.extend(ids)
            for p in names:
                occurrence.extend([next(instance)] * count[p])
            chain.append(len(states))
            where.append(f"take {t.name!r}, frames {start}-{end - 1} ({' '.join(names) if len(names) < 4 else 'whole take'})")
    if not frames:  # no labelled take (a chunk of unlabelled takes): no segments, no chain positions
        dim = obs[0].shape[1] if obs else 0
        return TrainingChains(np.zeros((0, dim)), np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64),
                              np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), (), np.zeros(0, dtype=np.int64))
    return TrainingChains(np.concatenate(frames), np.array(bounds), np.array(take), np.array(chain), np.array(states), tuple(where),
                    np.array(occurrence))


def equal_split(seg: TrainingChains, counts: int | tuple[int, ...], mode: str, corpus: Corpus | None) -> np.ndarray:
    """The chain position of every frame when each labelled instance is split into equal parts, one per state of its
    primitive: isolated, a segment into its chain's states; embedded, each labelled instance of the take (the corpus
    gives them; ``counts`` per primitive in its primitive order, or one int for all)."""
    pos = np.zeros(len(seg.obs), dtype=np.int64)
    if mode == "isolated":
        # np.array_split(range(L), K) per segment, for all frames at once: with q, r = divmod(L, K) the first r
        # parts have q + 1 frames and the others q, so local frame i is in part i // (q + 1) below r (q + 1), else
        # in r + (i − r (q + 1)) // q
        L, K = np.diff(seg.bounds), np.diff(seg.chain)
        frame_seg = np.repeat(np.arange(len(L)), L)
        i = np.arange(len(frame_seg)) - seg.bounds[:-1][frame_seg]
        q, r = (L // K)[frame_seg], (L % K)[frame_seg]
        big = r * (q + 1)
        return np.where(i < big, i // (q + 1), r + (i - big) // np.maximum(q, 1)).astype(np.int64)
    assert corpus is not None, "embedded mode needs the corpus' labels"
    count = dict(zip(corpus.primitives, [counts] * len(corpus.primitives) if isinstance(counts, int) else counts))
    for g, t in enumerate([t for t in corpus.takes if t.segments]):
        first, at = t.segments[0].start, 0
        for s in t.segments:
            for k, part in enumerate(np.array_split(np.arange(s.start - first, s.end - first), count[s.name])):
                pos[seg.bounds[g] + part] = at + k
            at += count[s.name]
    return pos


def hard_statistics(seg: TrainingChains, pos: np.ndarray, n_takes: int, n_total: int) -> tuple:
    """G, S1, S2 per (take, state) and frames per chain position from a hard alignment ``pos`` (N,)."""
    frame_seg = np.repeat(np.arange(len(seg.take)), np.diff(seg.bounds))
    chain_pos = seg.chain[frame_seg] + pos
    state = seg.states[chain_pos]
    cell = seg.take[frame_seg] * n_total + state  # (take, state) as one index
    # the frames summed per cell by a 0/1 matrix (N frames -> cells) in frame order, as np.add.at would (the same
    # bits) at a tenth of its cost
    M = csr_matrix((np.ones(len(cell)), (cell, np.arange(len(cell)))), shape=(n_takes * n_total, len(cell)))
    D = seg.obs.shape[1]
    G = np.bincount(cell, minlength=n_takes * n_total).astype(float).reshape(n_takes, n_total)
    S1 = np.asarray(M @ seg.obs).reshape(n_takes, n_total, D)
    S2 = np.asarray(M @ seg.obs**2).reshape(n_takes, n_total, D)
    occ = np.bincount(chain_pos, minlength=len(seg.states)).astype(float)
    return G, S1, S2, occ


def ridge_solve(A: np.ndarray, B: np.ndarray, weight: np.ndarray, ridge: float | np.ndarray, what: list[str]) -> np.ndarray:
    """Solve X A_reg = B per state: A (S, k, k) symmetric, B (S, d, k) -> X (S, d, k), A_reg = A + ridge·weight·I'
    (not the bias) for a scalar ridge, A + weight·P for a penalty matrix P (k, k) (basis.Basis.penalty). A_reg whose
    condition number exceeds 1e12 (λ_min ≤ 10⁻¹² |λ_max|) is refused with the name of its state; X = B A_reg⁻¹."""
    return B @ ridge_inverse(A, weight, ridge, what)


def ridge_inverse(A: np.ndarray, weight: np.ndarray, ridge: float | np.ndarray, what: list[str],
                  xi: np.ndarray | None = None) -> np.ndarray:
    """A_reg⁻¹ (S, k, k) of ``ridge_solve``'s A_reg (the same arguments), refused as it says; given regressors ξ (k,),
    A_reg⁻¹ ξ (S, k) instead, as L⁻ᵀ (L⁻¹ ξ) from the Cholesky factor A_reg = L Lᵀ (a triangular inverse a state, a
    third of the inverse's cost): for the leave-one-take-out search, which needs H ξ = B (A_reg⁻¹ ξ) for one take's ξ
    only, not H (S, d, k) itself."""
    k = A.shape[1]
    reg = A.copy()
    if np.ndim(ridge) == 2:
        reg += weight[:, None, None] * ridge
    else:
        idx = np.arange(1, k)
        reg[:, idx, idx] += ridge * weight[:, None]
    inv = l_inv = size = None  # size: ‖A⁻¹‖_F or a bound on it, per state, where a Cholesky factor exists
    proven = False
    if k > 1:
        finite = np.isfinite(reg).all(axis=(1, 2))
        if finite.all():
            with contextlib.suppress(np.linalg.LinAlgError):  # not positive definite (or singular): the eigenvalues decide
                L = np.linalg.cholesky(reg)
                if xi is None:
                    inv = np.linalg.inv(reg)
                    size = np.linalg.norm(inv, axis=(1, 2))  # ‖A⁻¹‖_F
                else:
                    out = [dtrtri(f, lower=1) for f in L]
                    if all(info == 0 for _, info in out):
                        l_inv = np.stack([f for f, _ in out])
                        size = np.sum(l_inv**2, axis=(1, 2))  # ‖L⁻¹‖_F² = trace A⁻¹ ≥ ‖A⁻¹‖_F
                proven = size is not None and bool(np.all(np.linalg.norm(reg, axis=(1, 2)) * size < 1e11))
        # positive definite with cond₂(A) ≤ ‖A‖_F ‖A⁻¹‖_F below 1e11 for every state passes the eigenvalue test (the
        # decade's margin: near 1e12 both sides' rounding, ~1e-5 relative, could disagree), which then need not be run
        # (in the leave-one-take-out search it cost more than the solves)
        if not proven:
            eig = np.linalg.eigvalsh(np.where(finite[:, None, None], reg, 1.0))  # ascending, per state
            bad = np.flatnonzero(~finite | (eig[:, 0] <= 1e-12 * np.abs(eig[:, -1])))
            if bad.size:
                raise ModelError(
                    f"the regression for {what[bad[0]]} is singular: too few takes with distinct factors for "
                    f"{k - 1} factors (it needs at least {k}); use `ridge` (e.g. 0.1) or the plain HMM (`no_regression`)"
                )
    if xi is None:
        return np.linalg.inv(reg) if inv is None else inv
    if l_inv is not None:
        return np.einsum("sji,sj->si", l_inv, l_inv @ xi)  # L⁻ᵀ (L⁻¹ ξ)
    return np.linalg.solve(reg, np.broadcast_to(xi, reg.shape[:2])[..., None])[..., 0]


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
    A, B = regression_sums(G, S1, xi)
    return Stats(G.sum(axis=0), A, B, S2.sum(axis=0), ((chain0, occ),), ((seg0, ll),), align)


def regression_sums(G: np.ndarray, S1: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The regression's sums over takes n from per-take sums G (n, S) and S1 (n, S, 3D) and regressors xi (n, k):
    A (S, k, k) = Σ_n G_n ξ_n ξ_nᵀ and B (S, 3D, k) = Σ_n S_n ξ_nᵀ, by BLAS products (a third-order einsum took 10×
    as long on the radial basis' k = 46)."""
    n, k = xi.shape
    A = np.stack([(xi * G[:, s, None]).T @ xi for s in range(G.shape[1])]) if G.shape[1] else np.zeros((0, k, k))
    B = (xi.T @ S1.reshape(n, -1)).reshape(k, G.shape[1], -1).transpose(1, 2, 0)
    return A, B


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


#: ``e_step_sums`` forms each segment's means and its B update in its loops, D·k work per state visit: for the paper's
#: k = 7 that beats per-take arrays, for a radial basis' k = 71 the per-take arrays and BLAS products are 2.4× faster
#: (an EM iteration of 10⁵ frames 0.108 s against 0.259)
SUMS_MAX_K = 8


def chains_statistics(seg: TrainingChains, xi: np.ndarray, n_total: int, step: str, model: tuple | None, want_sq: bool,
                      init_pos: np.ndarray | None = None, chain0: int = 0, seg0: int = 0,
                      keep: Callable[[tuple], None] | None = None) -> Stats:
    """One pass over some takes' chains: ``step`` 'hard' (statistics of the alignment ``init_pos``), 'viterbi'
    (realign with ``model`` = (H, var, stay), then hard statistics) or 'em' (the E-step, soft statistics).
    ``keep((G, S1, S2, occ))`` receives the per-take sums before they are summed (the leave-one-take-out needs them);"""
    n = xi.shape[0]
    if step == "em" and keep is None and xi.shape[1] <= SUMS_MAX_K:  # the sums straight from the kernel (hmm.e_step_sums)
        H, var, stay = model
        with np.errstate(divide="ignore"):  # a_ii = 0 gives log a_ii = −inf: that state is left at once
            g, A, B, Q, occ, ll = e_step_sums(seg.batch(), np.ascontiguousarray(H), np.ascontiguousarray(xi), 1.0 / var,
                                              gaussian_constants(var), np.log(stay), np.log1p(-stay), want_sq)
        return Stats(g, A, B, Q, ((chain0, occ),), ((seg0, ll),))
    if step == "em":
        G, S1, S2, occ, ll = e_step(seg.batch(), state_params(*model, xi), want_sq)
        if keep:
            keep((G, S1, S2, occ))
        return take_statistics(G, S1, S2, xi, occ, ll, chain0, seg0)
    pos = init_pos if step == "hard" else viterbi_segments(seg.batch(), state_params(*model, xi))[0]
    G, S1, S2, occ = hard_statistics(seg, pos, n, n_total)
    if keep:
        keep((G, S1, S2, occ))
    return take_statistics(G, S1, S2, xi, occ, np.zeros(len(seg.take)), chain0, seg0, ((seg0, alignment_digest(pos)),))


#: Frames per chunk of takes in streaming EM: a chunk's frames and posteriors are in memory at once.
CHUNK_FRAMES = 1 << 16

#: A pass over the corpus: step, model (H, var, stay) or None, want_sq -> the summed Stats.
Pass = Callable[[str, "tuple | None", bool], Stats]


@dataclass(frozen=True, eq=False)
class Fit:
    """EM's result: H (S, 3D, k), var (S, 3D), stay (S,), expected frames per chain position occ, log-likelihoods;
    for an in-memory fit, the last pass's per-take sums (G, S1, S2, occ) and the chains (for the cross-validation)."""

    H: np.ndarray
    var: np.ndarray
    stay: np.ndarray
    occ: np.ndarray
    history: list[float]
    stats: tuple | None = None
    seg: TrainingChains | None = None


def fit(seg: TrainingChains, xi: np.ndarray, init_pos: np.ndarray, n_total: int, cfg: TrainConfig, floor: np.ndarray,
        state_names: list[str], progress: Callable[[int, float], None] | None = None,
        penalty: float | np.ndarray | None = None) -> Fit:
    """``run_em`` with all takes in memory at once (``train`` streams them in chunks instead).

    ``penalty``: the ridge λ or the basis' penalty matrix P (k, k) (default ``cfg.ridge``). ``Fit.stats`` holds the
    last pass's per-take sufficient statistics (G, S1, S2, occ) for generation.crossval's leave-one-take-out."""
    last: list[tuple] = []

    def one_pass(step: str, model: tuple | None, want_sq: bool) -> Stats:
        last[:] = []
        return chains_statistics(seg, xi, n_total, step, model, want_sq, init_pos, keep=last.append)

    result = run_em(one_pass, seg.states, seg.where, int(seg.bounds[-1]), n_total, cfg, floor, state_names, progress,
                    cfg.ridge if penalty is None else penalty)
    return replace(result, stats=last[0], seg=seg)


def run_em(one_pass: Pass, chain_states: np.ndarray, where: tuple[str, ...], n_frames: int, n_total: int, cfg: TrainConfig,
           floor: np.ndarray, state_names: list[str], progress: Callable[[int, float], None] | None = None,
           penalty: float | np.ndarray | None = None) -> Fit:
    """Hard-alignment initialisation, optional segmental k-means, then EM (module docstring), with every pass over
    the takes done by ``one_pass`` (in memory, streamed in chunks, or on a Dask cluster: the M-step here sees only
    the Stats sums).

    chain_states (C,): the state of every chain position of the corpus-wide layout; where (G,) names the segments;
    penalty: the ridge λ or the basis' penalty matrix P (k, k) (default ``cfg.ridge``).
    """
    penalty = cfg.ridge if penalty is None else penalty
    visits = np.bincount(chain_states, minlength=n_total).astype(float)

    def m_step(st: Stats, var_old=None, stay_old=None):
        g_state, A, B = st.g, st.A, st.B
        empty = np.flatnonzero(g_state < 1e-6)
        if empty.size:
            raise ModelError(f"{state_names[empty[0]]} receives no frames; check its labels or use fewer `n_states`")
        H = ridge_solve(A, B, g_state, penalty, state_names)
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
        # a penalty matrix (a nonlinear basis) makes EM ascend the penalised likelihood: the plain one may dip a little
        if history and total < history[-1] - 1e-6 * abs(history[-1]) and np.ndim(penalty) == 0:
            warnings.warn(f"EM iteration {it + 1}: log-likelihood decreased from {history[-1]:.3f} to {total:.3f}", stacklevel=2)
        history.append(total)
        if progress:
            progress(it + 1, total)
        if len(history) > 1 and total - history[-2] < cfg.tol * n_frames:
            break
        H, var, stay = m_step(stats, var, stay)
    return Fit(H, var, stay, occ, history)


def regress_durations(ds: list[np.ndarray], Xs: list[np.ndarray], ridge: float | np.ndarray, whats: list[str]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Duration-mean coefficients (S, k) of S states, each regressed on its visits' ξ rows Xs[s] (n_s, k) from their
    durations ds[s] (n_s,), with a ridge on the non-bias terms (at least 1e-6, as there is one sample per visit; or
    the basis' penalty matrix P (k, k), its diagonal beyond the bias at least 1e-6) weighted by n_s, in one
    ``ridge_solve``; and the residual variances (S,) (at least ¼ frame²)."""
    k = Xs[0].shape[1]
    if np.ndim(ridge) == 2:
        ridge = ridge[:k, :k].copy()
        idx = np.arange(1, len(ridge))
        ridge[idx, idx] += 1e-6  # one sample per visit: a radial block penalised by a near-singular K needs the floor too
    else:
        ridge = max(ridge, 1e-6)
    A = np.stack([X.T @ X for X in Xs])
    B = np.stack([(X.T @ d)[None] for d, X in zip(ds, Xs)])
    coef = ridge_solve(A, B, np.array([float(len(d)) for d in ds]), ridge, whats)[:, 0]
    return coef, np.array([max(float(np.mean((d - X @ c) ** 2)), 0.25) for d, X, c in zip(ds, Xs, coef)])


@dataclass(frozen=True, eq=False)
class Durations:
    """State-duration Gaussians: pooled per state (H (S_total, k), var (S_total,)), and for primitives that occur more
    than once in a take, per occurrence: contexts ('stay#0', 'stay#1', …), ctx_H (C, S, k), ctx_var (C, S) with S the
    largest state count (a primitive with fewer states uses the first of them)."""

    H: np.ndarray
    var: np.ndarray
    contexts: tuple[str, ...]
    ctx_H: np.ndarray
    ctx_var: np.ndarray


def fit_durations(seg: TrainingChains, occ: np.ndarray, xi: np.ndarray, n_total: int, cfg: TrainConfig,
                  primitives: tuple[str, ...] = (), counts: tuple[int, ...] | None = None,
                  penalty: float | np.ndarray | None = None, keep: np.ndarray | None = None) -> Durations:
    """Per state a duration Gaussian over its visits' expected frames, mean regressed on ξ (or on [1]); ``keep``
    (takes,) bool: the visits of these takes only (model.select's leave-one-take-out).

    A primitive that appears twice in a take (``stay`` opens and closes a catch-and-throw) gets a model per
    occurrence too: pooled, the opening stay would inherit half the closing one's length.
    """
    penalty = cfg.ridge if penalty is None else penalty
    if counts is None:
        counts = (cfg.n_states,) * len(primitives)
    first = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    take_of_pos = np.repeat(seg.take, np.diff(seg.chain))
    used = np.ones(len(seg.states), dtype=bool) if keep is None else keep[take_of_pos]
    k = xi.shape[1]
    dxi = xi if cfg.duration_regression else xi[:, :1]

    def regress(rows: list[np.ndarray], whats: list[str]) -> tuple[np.ndarray, np.ndarray]:  # rows: each state's visits
        return regress_durations([occ[r] for r in rows], [dxi[take_of_pos[r]] for r in rows], penalty, whats)

    H = np.zeros((n_total, k))
    var = np.ones(n_total)
    if n_total:
        coef, var = regress([np.flatnonzero((seg.states == s) & used) for s in range(n_total)],
                            [f"the duration of state {s}" for s in range(n_total)])
        H[:, : coef.shape[1]] = coef
    S = max(counts) if len(counts) else 0
    contexts, ctx_H, ctx_var = [], [], []
    occurrence = seg.occurrence if seg.occurrence is not None else np.zeros(len(seg.states), dtype=int)
    for p, name in enumerate(primitives):
        mine = (seg.states >= first[p]) & (seg.states < first[p + 1]) & used
        if not mine.any() or occurrence[mine].max() == 0:
            continue
        for j in range(int(occurrence[mine].max()) + 1):
            rows = [np.flatnonzero((seg.states == first[p] + kk) & (occurrence == j) & used) for kk in range(counts[p])]
            if min(len(r) for r in rows) < 3:  # too few visits of a state in this occurrence: the pooled model serves
                continue
            h, v = np.zeros((S, k)), np.ones(S)
            coef, v[: counts[p]] = regress(rows, [f"the duration of {name}#{j}"] * counts[p])
            h[: counts[p], : coef.shape[1]] = coef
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


def check_magnitudes(paths: list, statics: list[np.ndarray], names: list[str], limit: float = 1e9) -> None:
    """ModelError naming the take's BVH file (``paths``, one a take), frame and column of a feature value too large
    to train on (|x| > ``limit``: its square overflows the moments)."""
    for path, c in zip(paths, statics):
        big = ~(np.abs(c) <= limit)
        if big.any():
            f, k = map(int, np.argwhere(big)[0])
            raise ModelError(f"{path}: frame {f}: {names[k]} = {c[f, k]:.3g} is too large to train on (|value| > {limit:g})")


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


def warn_unused_settings(cfg: TrainConfig, regression: bool) -> None:
    """Warn of settings given that the configuration then never reads (``--basis linear --rbf-width 2`` trained
    without a word about the width): the radial ones without the radial basis, the nonlinear ridge with the linear
    one, every regression setting without regression."""
    given = {"ridge": cfg.ridge, "ridge_nonlinear": cfg.ridge_nonlinear, "rbf_width": cfg.rbf_width}
    unused = (list(given) + (["basis"] if cfg.basis != "auto" else [])) if not regression else \
        ["ridge_nonlinear", "rbf_width"] if cfg.basis == "linear" else ["rbf_width"] if cfg.basis == "quadratic" else []
    named = [n for n in unused if n == "basis" or given.get(n) is not None]
    if named:
        why = "without regression (no factors, or regression turned off)" if not regression else f"with the {cfg.basis} basis"
        warnings.warn(f"{', '.join(f'`{n}`' for n in named)} {'does' if len(named) == 1 else 'do'} nothing {why}", stacklevel=3)


def warn_constant_factors(corpus: Corpus) -> None:
    """Warn of factors with the same value in every take (a spread ``factor_scaling`` takes for none): the regression
    has nothing to learn from them, and a motion at any other value of theirs is extrapolated (or refused); with
    every factor so, the model is the plain HMM. Before, a column left at one value trained in silence."""
    std = corpus.factors.std(axis=0)
    flat = [k for k in range(len(corpus.factor_names)) if not std[k] > 1e-12]  # factor_scaling's rule
    if not flat:
        return
    names = ", ".join(f"{corpus.factor_names[k]} (= {corpus.factors[0, k]:g})" for k in flat)
    whole = " — every factor, so the model is the plain HMM" if len(flat) == len(corpus.factor_names) else ""
    warnings.warn(f"{names}: the same in every take{whole}; the regression cannot learn from "
                  f"{'it' if len(flat) == 1 else 'them'} (give takes that vary {'it' if len(flat) == 1 else 'them'}, or leave the "
                  "column out)", stacklevel=3)


#: the leave-one-take-out chooser of open settings: generation.crossval.choose registers itself on import (it
#: generates held-out takes, a later stage than training, which imports this module); ``train`` imports it at need
_CHOOSERS: list[Callable] = []


def register_chooser(choose: Callable) -> None:
    """Install ``choose(prepared, config, candidates, fit_model) -> (candidate, selection table)``."""
    if choose not in _CHOOSERS:
        _CHOOSERS.append(choose)


@dataclass(frozen=True, eq=False)
class Prepared:
    """What every candidate fit of one corpus shares: the representation, observations (per take, (T, 3D)), the
    factor standardisation and standardised factors z (N, m), the variance floor (3D,)."""

    corpus: Corpus
    rep: object
    obs: list[np.ndarray]
    mean_f: np.ndarray
    scale_f: np.ndarray
    z: np.ndarray
    floor: np.ndarray
    regression: bool
    static_range: np.ndarray  # (2, D) smallest and largest static value in the training data
    targets: tuple[np.ndarray, np.ndarray] | None = None  # what the radial basis' widths are fitted to (basis_targets)
    _scales: dict = field(default_factory=dict, repr=False)  # scales() by take left out (None: all takes)

    def scales(self, leave_out: int | None = None) -> LengthScales | None:
        """The marginal-likelihood length scales of the targets (``lengthscales``), without take ``leave_out``
        (from the all-takes optimum: one take less moves it little), each fitted once."""
        if self.targets is None:
            return None
        if leave_out not in self._scales:
            idx, Y = self.targets
            keep = idx != leave_out
            start = None if leave_out is None else self.scales()
            self._scales[leave_out] = fit_lengthscales(self.z[idx[keep]], Y[keep], start)
        return self._scales[leave_out]


def factor_scaling(corpus: Corpus) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The factors' mean (m,) and standard deviation (m,) (1 where a factor is constant), and the standardised
    factors z (N, m) = (f − mean) / scale."""
    f = corpus.factors
    m = f.shape[1]
    mean_f = f.mean(axis=0) if m else np.zeros(0)
    scale_f = f.std(axis=0) if m else np.zeros(0)
    scale_f = np.where(scale_f > 1e-12, scale_f, 1.0)
    return mean_f, scale_f, (f - mean_f) / scale_f if m else f


def prepare(corpus: Corpus, cfg: TrainConfig) -> Prepared:
    """Encode the takes, standardise the factors and set the variance floor (once for all candidates), every take
    in memory (the cross-validation's fits; ``train``'s final fit streams through ``fit_streamed``)."""
    rep = fit_representation(cfg.representation, [t.motion for t in corpus.takes])
    statics = [rep.encode(t.motion) for t in corpus.takes]
    check_magnitudes([t.bvh_path for t in corpus.takes], statics, rep.column_names())
    warn_rare_primitives(corpus, [t for t in corpus.takes if t.segments])
    if rep.kind == "euler":
        warn_euler_jumps(corpus, statics, rep.column_names())
    obs = [deltas(c) for c in statics]
    mean_f, scale_f, z = factor_scaling(corpus)
    floor = cfg.var_floor * np.concatenate(obs).var(axis=0) + 1e-8
    every = np.concatenate(statics)
    regression = cfg.regression and corpus.factors.shape[1] > 0
    wants_rbf = regression and cfg.basis in ("rbf", "auto")
    return Prepared(corpus, rep, obs, mean_f, scale_f, z, floor, regression, np.stack([every.min(axis=0), every.max(axis=0)]),
                    basis_targets(corpus) if wants_rbf else None)


def basis_targets(corpus: Corpus, joints: tuple[str, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The takes the radial basis' widths are fitted to (``lengthscales.normalised_takes``: the most common sequence,
    time-normalised joint positions), as (indices (n,), Y (n, P)); a corpus read without motions loads those takes."""
    from .lengthscales import normalised_takes

    takes = corpus.takes
    return normalised_takes([t.sequence for t in takes], [[(s.start, s.end) for s in t.segments] for t in takes],
                            lambda n: prepare_motion(takes[n].load_motion(), joints).positions())


def penalty_of(basis: Basis, m: int, ridge: float, ridge_nonlinear: float | None) -> float | np.ndarray:
    """The M-step's ridge: the scalar λ for the paper's linear basis (the exact arithmetic of mrhmm ≤ 0.1), else the
    basis' penalty matrix."""
    return ridge if basis.kind in ("linear", "none") else basis.penalty(m, ridge, ridge_nonlinear)


def _model(corpus: Corpus, cfg: TrainConfig, counts: tuple[int, ...], basis: Basis, ridge: float, ridge_nonlinear: float | None,
           result: Fit, dur: Durations, rep: Representation, static_range: np.ndarray) -> Model:
    """The Model of one fit: parameters, durations, the factor scaling and the settings that made it."""
    mean_f, scale_f, _ = factor_scaling(corpus)
    uniform = len(set(counts)) == 1
    settings = {**asdict(cfg), "unit_cm": float(corpus.meta.get("unit_cm", 1.0)), "factor_units": list(corpus.factor_units)}
    if cfg.basis != "linear" or cfg.ridge is None or cfg.n_states is None or not isinstance(cfg.n_states, int):
        settings.update(ridge_used=ridge, ridge_nonlinear_used=ridge_nonlinear, basis_used=basis.kind,
                        state_counts_used=list(counts))
    labelled = [t for t in corpus.takes if t.segments]
    return Model(
        primitives=corpus.primitives, n_states=counts[0] if uniform else 0, H=result.H, var=result.var, stay=result.stay,
        dur_H=dur.H, dur_var=dur.var, dur_contexts=dur.contexts, dur_ctx_H=dur.ctx_H, dur_ctx_var=dur.ctx_var,
        factor_names=corpus.factor_names, factor_mean=mean_f, factor_scale=scale_f, train_factors=corpus.factors,
        representation=rep, frame_time=corpus.frame_time,
        sequences=dict(Counter(" ".join(t.sequence) for t in labelled)), settings=settings,
        log_likelihood=np.array(result.history), state_counts=() if uniform else tuple(counts), basis=basis,
        static_range=static_range,
    )


def _state_names(primitives: tuple[str, ...], counts: tuple[int, ...]) -> list[str]:
    return [f"state {k + 1} of {p!r}" for p, c in zip(primitives, counts) for k in range(c)]


def fit_model(prep: Prepared, cfg: TrainConfig, counts: tuple[int, ...], basis: Basis, ridge: float,
              ridge_nonlinear: float | None, progress: Callable[[int, float], None] | None = None) -> tuple[Model, Fit]:
    """EM with every take in memory for one choice of state counts, basis and ridges, the duration models, and the
    Model; with the Fit (its per-take sufficient statistics feed generation.crossval)."""
    corpus = prep.corpus
    n_total = int(sum(counts))
    basis = basis if prep.regression else Basis("none")
    xi = basis.features(prep.z) if prep.regression else np.ones((len(corpus.takes), 1))
    penalty = penalty_of(basis, prep.z.shape[1], ridge, ridge_nonlinear)
    seg = build_segments(corpus, prep.obs, corpus.primitives, counts, cfg.mode)
    result = fit(seg, xi, equal_split(seg, counts, cfg.mode, corpus), n_total, cfg, prep.floor,
                 _state_names(corpus.primitives, counts), progress, penalty)
    dur = fit_durations(seg, result.occ, xi, n_total, cfg, corpus.primitives, counts, penalty)
    return _model(corpus, cfg, counts, basis, ridge, ridge_nonlinear, result, dur, prep.rep, prep.static_range), result


def fit_streamed(corpus: Corpus, cfg: TrainConfig, counts: tuple[int, ...], basis: Basis, ridge: float,
                 ridge_nonlinear: float | None, progress: Callable[[int, float], None] | None = None, *, client=None,
                 store: FeatureStore | None = None, joints: tuple[str, ...] | None = None, chunk_frames: int = CHUNK_FRAMES,
                 feature_progress: Callable[[int, int], None] | None = None, threads: int = 1) -> Model:
    """``fit_model`` with the takes streamed in chunks of about ``chunk_frames`` frames (model.stream): the
    features through the feature store ``store`` (or in memory when it is None and the corpus holds its motions),
    each EM pass the tree sum of the chunks' Stats, on the Dask ``client``'s workers if given, else in ``threads``
    threads (``stream.chunk_passes``). Memory is O(threads × chunk + model); the model equals the in-memory one to
    rounding, whatever the threads."""
    from . import stream

    regression = cfg.regression and corpus.factors.shape[1] > 0
    _, _, z = factor_scaling(corpus)
    basis = basis if regression else Basis("none")
    xi = basis.features(z) if regression else np.ones((len(corpus.takes), 1))
    penalty = penalty_of(basis, z.shape[1], ridge, ridge_nonlinear)
    n_total = int(sum(counts))
    layout = build_segments(corpus, [np.zeros((t.motion.n_frames, 0)) for t in corpus.takes], corpus.primitives, counts, cfg.mode)
    first = prepare_motion(corpus.takes[0].load_motion(), joints)
    rep, statics = None, None
    if store is None:  # the corpus is in memory: so are its features
        motions = [prepare_motion(t.load_motion(), joints) for t in corpus.takes]
        rep = fit_representation(cfg.representation, [first]) if cfg.representation == "euler" else Representation(
            "rotvec", first.skeleton, mean_rotations(sum(rotation_moments(mo) for mo in motions)))
        statics = [rep.encode(mo) for mo in motions]
    chunks = stream.make_chunks(corpus, layout, xi, cfg, counts, chunk_frames, statics)
    rep, chunks, summaries, jumps = stream.prepared_chunks(len(corpus.takes), chunks, rep, cfg.representation, first, joints,
                                                           store, client, feature_progress)
    if rep.kind == "euler":
        for text in euler_jump_warnings(corpus, jumps, rep.column_names()):
            warnings.warn(text, stacklevel=3)
    whole = stream.merge_summaries(summaries)
    floor = cfg.var_floor * whole.m2 / max(whole.n, 1) + 1e-8
    if client is None:
        def one_pass(step: str, model: tuple | None, want_sq: bool) -> Stats:
            with contextlib.closing(stream.chunk_passes(chunks, step, model, want_sq, threads)) as parts:
                return tree_sum(parts)  # an error in the sums (a Ctrl-C) closes the pass: its threads stop now
    else:
        from .distributed import ChunkPass

        one_pass = ChunkPass(client, chunks)
    result = run_em(one_pass, layout.states, layout.where, int(layout.bounds[-1]), n_total, cfg, floor,
                    _state_names(corpus.primitives, counts), progress, penalty)
    dur = fit_durations(layout, result.occ, xi, n_total, cfg, corpus.primitives, counts, penalty)
    return _model(corpus, cfg, counts, basis, ridge, ridge_nonlinear, result, dur, rep, np.stack([whole.lo, whole.hi]))


def _check(corpus: Corpus, cfg: TrainConfig) -> None:
    """Refuse corpora that cannot be trained with ``cfg``, naming the parameter, take and frames (the settings alone are
    ``TrainConfig.__post_init__``'s)."""
    n = cfg.n_states
    if isinstance(n, tuple) and len(n) != len(corpus.primitives):
        raise ModelError(f"`n_states` gives {len(n)} counts for the corpus' {len(corpus.primitives)} primitives "
                         f"({' '.join(corpus.primitives)})")
    labelled = [t for t in corpus.takes if t.segments]
    if not labelled:
        raise ModelError(f"{corpus.root}: no labelled takes to train on (label them, or use `mrhmm align`)")
    if n is not None:
        count = dict(zip(corpus.primitives, n if isinstance(n, (tuple, list)) else [n] * len(corpus.primitives)))
        for t in labelled:
            for s in t.segments:
                S = count[s.name]
                if s.length < S:
                    raise ModelError(f"take {t.name!r}: primitive {s.name!r} at frames {s.start}-{s.end - 1} has {s.length} "
                                     f"frames; a {S}-state model needs at least {S} (fix the labels or use fewer `n_states`)")


def train(corpus: Corpus, config: TrainConfig = TrainConfig(), progress: Callable[[int, float], None] | None = None,
          report: Callable[[str], None] | None = None, *, client=None, feature_store: FeatureStore | str | Path | None = None,
          joints: tuple[str, ...] | None = None, chunk_frames: int = CHUNK_FRAMES,
          feature_progress: Callable[[int, int], None] | None = None, threads: int | None = None) -> Model:
    """Train a multiple-regression HMM on a labelled corpus (module docstring: the EM equations).

    What the config leaves open (n_states None, basis 'auto' with its ridges and width) is chosen by
    leave-one-take-out joint-position error on the corpus (generation.crossval, every take in memory; on a corpus
    of more than SEARCH_TAKES takes, on that many evenly spaced ones); the model file keeps that table. The final
    fit streams every take in chunks (``fit_streamed``).

    Parameters
    ----------
    corpus : Corpus
        Labelled takes; every column of takes.csv after ``labels`` is a factor. Loaded with ``motions=False``, its
        takes are read one at a time through the feature store.
    config : TrainConfig
        States per primitive, basis and ridges, EM iterations, variance floor, mode, representation, …
    progress : callable, optional
        ``progress(iteration, log_likelihood)`` after every E-step of the final fit.
    report : callable, optional
        ``report(text)`` with the selection's table when basis, ridges or state counts were chosen.
    client : dask.distributed.Client, optional
        Run the E-steps (and the features) on its workers; the model is the same as in-process (``tree_sum``).
    feature_store : FeatureStore or path, optional
        Where each take's features are cached (``model.store``); default: none for a corpus held in memory,
        ``CORPUS/.mrhmm/features`` for one loaded with ``Corpus.load(..., motions=False)`` (the user's cache for a
        corpus folder that cannot be written: ``FeatureStore.for_corpus``). With a store the
        features come from the BVH files (keyed by their content), not from motions changed in memory.
    joints : tuple of str or 'moving', optional
        Train on these joints only (the others folded in, ``Motion.select_joints``); 'moving': the joints that move
        in any take (``Corpus.moving_joints``, as ``--joints moving``).
    chunk_frames : int
        Frames per chunk of takes in the streamed E-step: memory is O(chunk + model), and the result does not
        depend on the chunking beyond rounding.
    feature_progress : callable, optional
        ``feature_progress(done, total)`` as the takes' features are ready.
    threads : int, optional
        Threads for the in-process E-step of the final fit (chunks at once; ignored with ``client``); default: the
        cores this process may use, at most ``stream.MAX_DEFAULT_THREADS``. Memory grows by a chunk a thread. The model
        does not depend on it beyond rounding.

    Returns
    -------
    Model
        H (S, 3D, k), variances (S, 3D), transitions and duration models; S = Σ states per primitive, k = ξ's length.
    """
    from .._cores import local_processes
    from .select import candidates, nonlinear_ridge
    from .stream import default_threads

    if not isinstance(corpus, Corpus):  # a folder's name, say: "'str' object has no attribute 'takes'"
        raise ModelError(f"train needs a Corpus (mrhmm.Corpus.load(folder)), got {type(corpus).__name__} {str(corpus)[:60]!r}")
    if not isinstance(config, TrainConfig):
        raise ModelError(f"`config` must be a TrainConfig (mrhmm.TrainConfig(basis=…)), got {type(config).__name__} {str(config)[:60]}")
    if isinstance(joints, str):  # taken letter by letter: "no joints named g, i, m, n, o, v"
        if joints != "moving":
            raise ModelError(f"`joints` must be joint names (a tuple) or 'moving', got the string {joints!r}")
        joints = tuple(corpus.moving_joints())
    if joints is not None:
        joints = tuple(joints)
        if not joints or not all(isinstance(j, str) and j for j in joints):  # () meant every joint, in silence
            raise ModelError(f"`joints` must name joints (None: every joint), got {joints!r}")
    cfg = config
    _check(corpus, cfg)
    for name, value in (("chunk_frames", chunk_frames), ("threads", 1 if threads is None else threads)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ModelError(f"`{name}` must be a whole number of at least 1, got {value}")
    if isinstance(feature_store, (str, Path)) and not str(feature_store).strip():
        raise ModelError("`feature_store` is an empty path: give a folder, or leave it out (the store goes beside the corpus)")
    store = None if feature_store is None and all(t.motion.has_values for t in corpus.takes) else (
        feature_store if isinstance(feature_store, FeatureStore) else
        FeatureStore(Path(feature_store).absolute()) if feature_store is not None else FeatureStore.for_corpus(Path(corpus.root).absolute()))
    if store is not None:
        store.check()  # now, not after the search
    warn_rare_primitives(corpus, [t for t in corpus.takes if t.segments])
    regression = cfg.regression and corpus.factors.shape[1] > 0
    if regression:
        warn_constant_factors(corpus)
    warn_unused_settings(cfg, regression)
    cands = candidates(corpus, cfg, regression)
    selection: dict = {}
    searched = None  # the search's preparation, where it is of this very corpus (its all-takes length scales reused)
    if len(cands) > 1:
        if not _CHOOSERS:  # here, not by `import mrhmm`: `from mrhmm.model.train import train` chooses too
            from ..generation import crossval  # noqa: F401  (registers its chooser)
        search = corpus if len(corpus.takes) <= SEARCH_TAKES else corpus.subset(
            np.unique(np.round(np.linspace(0, len(corpus.takes) - 1, SEARCH_TAKES)).astype(int)).tolist())
        mem = search if joints is None and all(t.motion.has_values for t in search.takes) else \
            search.map_motions(lambda mo: prepare_motion(mo, joints))
        with warnings.catch_warnings():  # the final fit warns of the same takes
            warnings.simplefilter("ignore")
            prep = prepare(mem, cfg)
        best, selection = _CHOOSERS[-1](prep, cfg, cands, fit_model)
        searched = prep if mem is corpus else None
        if len(search.takes) < len(corpus.takes):
            selection = {**selection, "method": f"{selection['method']}, on {len(search.takes)} of the {len(corpus.takes)} takes"}
        if report:
            from .model import format_selection

            report(format_selection(selection))
    else:
        best = cands[0]
    z = factor_scaling(corpus)[2]
    scales = None
    if regression and best.basis == "rbf":
        if searched is not None and searched.targets is not None:
            scales = searched.scales()
        else:
            idx, Y = basis_targets(corpus, joints)
            scales = fit_lengthscales(z[idx], Y)
    basis = Basis.fit(best.basis, z, best.width_factor or 1.0, scales) if regression else Basis("none")
    nonlinear = nonlinear_ridge(basis, best.ridge_nonlinear, best.ml_scale)
    model = fit_streamed(corpus, cfg, best.counts, basis, best.ridge, nonlinear, progress, client=client,
                         store=store, joints=joints, chunk_frames=chunk_frames, feature_progress=feature_progress,
                         threads=default_threads() if threads is None else local_processes(int(threads), "`threads`"))
    if selection:
        model = replace(model, selection=selection)
    return model

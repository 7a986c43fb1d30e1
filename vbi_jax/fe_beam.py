"""General bridges by finite elements: continuous spans, elastic supports, varying and damaged sections,
and their modes, computed once at set-up (issue 21, part 1).

A :class:`Beam` is a sequence of spans between supports; its flexural rigidity ``EI(x)`` and mass per length
``μ(x)`` are piecewise constant per span or functions of ``x``, reduced by :class:`Damage` over regions.
:func:`modes` discretises it with Hermite cubic Euler–Bernoulli elements (consistent mass), applies the
supports (rigid constraints removed from the system, finite vertical and rotational springs added to the
stiffness), solves ``K φ = ω² M φ`` by ``scipy.linalg.eigh`` and returns a :class:`ModalBasis`:
mass-normalised shapes with their first two derivatives tabulated on a grid (Hermite interpolation
inside each element), natural frequencies, and the number of modes EN 1991-2's cut-off asks for.

This runs outside any compiled code (numpy, scipy): the rollout reads the tables.

>>> b = Beam(spans=(20.0, 20.0), EI=2.4e10, mu=15e3)
>>> m = modes(b, n_modes=2)
>>> round(float(m.frequencies[1] / m.frequencies[0]), 4)
1.5622
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple, Sequence

import numpy as np
import scipy.linalg

from . import en1991
from .bridge import ModalBridge
from .validate import check_choice, check_int, check_real

SUPPORT_KINDS = ("pinned", "fixed", "spring", "free")
"""A support: ``pinned`` (no deflection, free rotation), ``fixed`` (neither), ``spring`` (vertical stiffness
``kv`` [N/m] and rotational ``kr`` [N·m/rad], each possibly ``inf``), ``free`` (a free end: nothing)."""


@dataclasses.dataclass(frozen=True)
class Support:
    """A support at ``x`` [m] along the bridge (0 … total length)."""

    x: float
    kind: str = "pinned"
    kv: float = np.inf
    kr: float = 0.0

    def __post_init__(self) -> None:
        check_real("Support.x", self.x)
        check_choice("Support.kind", self.kind, SUPPORT_KINDS)
        if self.kind == "spring":
            check_real("Support.kv", self.kv, lower=0.0, allow_inf=True)
            check_real("Support.kr", self.kr, lower=0.0, allow_inf=True)

    @property
    def stiffness(self) -> tuple[float, float]:
        """``(vertical [N/m], rotational [N·m/rad])``; ``inf`` for a rigid constraint."""
        return {"pinned": (np.inf, 0.0), "fixed": (np.inf, np.inf), "free": (0.0, 0.0)}.get(
            self.kind, (float(self.kv), float(self.kr)))


@dataclasses.dataclass(frozen=True)
class Damage:
    """A stiffness loss: ``EI`` times ``1 − fraction`` over ``[x0, x1]`` [m], ``0 ≤ fraction < 1``."""

    x0: float
    x1: float
    fraction: float

    def __post_init__(self) -> None:
        check_real("Damage.x0", self.x0, lower=0.0)
        check_real("Damage.x1", self.x1, lower=self.x0, lower_open=True)
        check_real("Damage.fraction", self.fraction, lower=0.0, upper=1.0, upper_open=True)


Profile = float | Sequence[float] | Callable


@dataclasses.dataclass(frozen=True)
class Beam:
    """A bridge: ``spans`` (n,) [m] end to end; ``EI`` [N·m²] and ``mu`` [kg/m]: a number, one per span, or
    a function of ``x`` (vectorised, [m] → values); ``supports``: :class:`Support`\\ s (default: pinned at
    every span end, a simply supported or continuous beam); ``damage``: :class:`Damage`\\ s; ``zeta``: the
    modal damping ratio, one number or one per mode (EN 1991-2 Table 6.6: :mod:`vbi_jax.en1991`)."""

    spans: tuple
    EI: Profile
    mu: Profile
    supports: tuple | None = None
    damage: tuple = ()
    zeta: float | tuple = 0.0

    def __post_init__(self) -> None:
        spans = np.atleast_1d(np.asarray(self.spans, float))
        if spans.ndim != 1 or spans.size == 0:
            raise ValueError(f"Beam.spans must be one or more span lengths [m], got {self.spans!r}")
        check_real("Beam.spans", spans, lower=0.0, lower_open=True)
        object.__setattr__(self, "spans", tuple(float(s) for s in spans))
        for name in ("EI", "mu"):
            value = getattr(self, name)
            if not callable(value):
                arr = np.atleast_1d(np.asarray(value, float))
                if arr.size not in (1, spans.size):
                    raise ValueError(f"Beam.{name} must be a number, one per span ({spans.size}) or a function of x, "
                                     f"got {arr.size} values")
                check_real(f"Beam.{name}", arr, lower=0.0, lower_open=True)
        supports = self.default_supports() if self.supports is None else tuple(self.supports)
        if not supports or all(s.kind == "free" for s in supports):
            raise ValueError("Beam.supports: a bridge needs at least one support (none given)")
        for s in supports:
            if not isinstance(s, Support):
                raise ValueError(f"Beam.supports must be vbi_jax.fe_beam.Support objects, got {type(s).__name__}")
            if not (0.0 <= s.x <= self.length):
                raise ValueError(f"Support.x = {s.x:g} m is outside the bridge [0, {self.length:g}] m")
        object.__setattr__(self, "supports", supports)
        for d in self.damage:
            if not isinstance(d, Damage):
                raise ValueError(f"Beam.damage must be vbi_jax.fe_beam.Damage objects, got {type(d).__name__}")
            if d.x1 > self.length:
                raise ValueError(f"Damage [{d.x0:g}, {d.x1:g}] m reaches past the bridge's end at {self.length:g} m")
        check_real("Beam.zeta", self.zeta, lower=0.0, upper=1.0, upper_open=True)

    @property
    def length(self) -> float:
        return float(sum(self.spans))

    @property
    def ends(self) -> np.ndarray:
        """The span ends (n + 1,) [m]."""
        return np.concatenate([[0.0], np.cumsum(self.spans)])

    def default_supports(self) -> tuple:
        return tuple(Support(float(x)) for x in np.concatenate([[0.0], np.cumsum(np.asarray(self.spans, float))]))

    def _profile(self, value, x):
        if callable(value):
            out = np.asarray(value(x), float)
            if out.shape != x.shape or not np.all(np.isfinite(out)) or np.any(out <= 0):
                raise ValueError("a Beam property given as a function must return positive finite values, one per x")
            return out
        arr = np.atleast_1d(np.asarray(value, float))
        if arr.size == 1:
            return np.full(x.shape, arr[0])
        span = np.clip(np.searchsorted(self.ends, x, side="right") - 1, 0, len(self.spans) - 1)
        return arr[span]

    def rigidity(self, x) -> np.ndarray:
        """``EI(x)`` [N·m²] with the damage applied, at positions ``x`` (...,) [m]."""
        x = np.asarray(x, float)
        EI = self._profile(self.EI, x)
        for d in self.damage:
            EI = np.where((x >= d.x0) & (x <= d.x1), EI * (1.0 - d.fraction), EI)
        return EI

    def mass(self, x) -> np.ndarray:
        """``μ(x)`` [kg/m] at positions ``x`` (...,) [m]."""
        return self._profile(self.mu, np.asarray(x, float))


class ModalBasis(NamedTuple):
    """Mass-normalised modes of a :class:`Beam` (∫ μ φ_i φ_j dx = δ_ij, so the modal mass is 1 kg).

    ``frequencies`` (n,) [Hz]; ``grid`` (G,) [m]; ``phi``, ``dphi`` [1/m], ``ddphi`` [1/m²] (G, n): the shapes
    [1/√kg] and their derivatives on the grid (exact Hermite interpolation inside each element; ``ddphi``
    linear per element); ``f_cut`` [Hz]: EN 1991-2's cut-off max(30 Hz, 1.5 f1, f3) (needs three modes);
    ``zeta`` (n,) modal damping ratios."""

    frequencies: np.ndarray
    grid: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray
    ddphi: np.ndarray
    f_cut: float
    zeta: np.ndarray


def hermite(xi, l):
    """Hermite cubic shape functions and their x-derivatives at local ``xi`` ∈ [0, 1] of an element of
    length ``l`` (or one length per point): each (len(xi), 4), DOFs (w₀, θ₀, w₁, θ₁)."""
    l = np.broadcast_to(np.asarray(l, float), np.shape(xi))  # one length, or one per point
    N = np.stack([1 - 3 * xi**2 + 2 * xi**3, l * (xi - 2 * xi**2 + xi**3), 3 * xi**2 - 2 * xi**3,
                  l * (-xi**2 + xi**3)], axis=1)
    dN = np.stack([-6 * xi + 6 * xi**2, l * (1 - 4 * xi + 3 * xi**2), 6 * xi - 6 * xi**2,
                   l * (-2 * xi + 3 * xi**2)], axis=1) / l[:, None]
    ddN = np.stack([-6 + 12 * xi, l * (-4 + 6 * xi), 6 - 12 * xi, l * (-2 + 6 * xi)], axis=1) / l[:, None] ** 2
    return N, dN, ddN


GAUSS = np.polynomial.legendre.leggauss(4)
"""Four-point Gauss–Legendre rule on [−1, 1]: exact for the cubic-times-cubic mass integrand with a constant
μ, and for EI varying up to quadratically inside an element."""


def mesh(beam: Beam, per_span: int, extra=()) -> np.ndarray:
    """Node positions: ``per_span`` elements per span, refined to put a node on every support and every
    damage edge."""
    nodes = [np.linspace(a, b, per_span + 1) for a, b in zip(beam.ends[:-1], beam.ends[1:])]
    points = np.concatenate(nodes + [np.asarray([s.x for s in beam.supports], float), np.asarray(extra, float)])
    for d in beam.damage:
        points = np.concatenate([points, [d.x0, d.x1]])
    points = np.unique(np.round(points, 12))
    return points


def element_matrices(beam: Beam, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each element's stiffness and consistent mass (E, 4, 4), DOFs (w₀, θ₀, w₁, θ₁): EI and μ integrated
    by :data:`GAUSS` inside each element."""
    g, w = GAUSS
    xi = (g + 1) / 2
    ke, me = np.zeros((nodes.size - 1, 4, 4)), np.zeros((nodes.size - 1, 4, 4))
    for e in range(nodes.size - 1):
        l = nodes[e + 1] - nodes[e]
        x = nodes[e] + xi * l
        N, _, ddN = hermite(xi, l)
        ke[e] = (ddN.T * (beam.rigidity(x) * w / 2 * l)) @ ddN
        me[e] = (N.T * (beam.mass(x) * w / 2 * l)) @ N
    return ke, me


def element_index(n_elements: int) -> tuple[np.ndarray, np.ndarray]:
    """The global DOF rows and columns (E, 4, 4) of each element's matrix entries."""
    index = 2 * np.arange(n_elements)[:, None] + np.arange(4)[None, :]
    shape = (n_elements, 4, 4)
    return np.broadcast_to(index[:, :, None], shape), np.broadcast_to(index[:, None, :], shape)


def assemble(elements: np.ndarray) -> np.ndarray:
    """The global matrix (2·nodes, 2·nodes) of element matrices ``elements`` (E, 4, 4): DOFs (w, θ) per node."""
    n = 2 * (elements.shape[0] + 1)
    out = np.zeros((n, n))
    np.add.at(out, element_index(elements.shape[0]), elements)
    return out


def constraints(beam: Beam, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The supports on the mesh: the free DOFs (2·nodes,) bool (rigid constraints removed), and the
    finite springs as DOF indices (k,) and stiffnesses (k,) [N/m or N·m/rad] to add to K's diagonal."""
    free = np.ones(2 * nodes.size, bool)
    dofs, values = [], []
    for s in beam.supports:
        i = int(np.argmin(np.abs(nodes - s.x)))
        for dof, k in zip((2 * i, 2 * i + 1), s.stiffness):
            if np.isinf(k):
                free[dof] = False
            elif k > 0:
                dofs.append(dof)
                values.append(k)
    return free, np.asarray(dofs, int), np.asarray(values, float)


class Discretisation(NamedTuple):
    """A :class:`Beam` on its mesh: ``nodes`` (N,) [m]; the elements' ``stiffness`` and ``mass`` (E, 4, 4);
    ``free`` (2N,) bool, the DOFs the supports leave free; ``spring_dofs`` (P,) and ``springs`` (P,) the finite
    support springs (:func:`constraints`); ``K`` and ``M`` (F, F) on the free DOFs, the springs in ``K``."""

    nodes: np.ndarray
    stiffness: np.ndarray
    mass: np.ndarray
    free: np.ndarray
    spring_dofs: np.ndarray
    springs: np.ndarray
    K: np.ndarray
    M: np.ndarray


def discretise(beam: Beam, per_span: int) -> Discretisation:
    """``beam`` with ``per_span`` cubic elements per span (:func:`mesh`), its supports applied."""
    per_span = check_int("per_span", per_span, lower=2, upper=10_000)
    nodes = mesh(beam, per_span)
    stiffness, mass = element_matrices(beam, nodes)
    K, M = assemble(stiffness), assemble(mass)
    free, springs, values = constraints(beam, nodes)
    np.add.at(K, (springs, springs), values)
    return Discretisation(nodes, stiffness, mass, free, springs, values, K[np.ix_(free, free)], M[np.ix_(free, free)])


def influence_line(disc: Discretisation, at: float, x) -> np.ndarray:
    """The static deflection at ``at`` [m] under a unit upward force at each of ``x`` (P,) [m]: (P,) [m/N].

    By Maxwell's reciprocity it is the deflection along ``x`` under a unit force at ``at``: one solve
    with the full stiffness (every mode, no truncation), exact for cubic elements between the nodes."""
    nodes = disc.nodes
    e = int(np.clip(np.searchsorted(nodes, at, side="right") - 1, 0, nodes.size - 2))
    load = np.zeros(2 * nodes.size)
    load[2 * e:2 * e + 4] = hermite(np.asarray([(at - nodes[e]) / (nodes[e + 1] - nodes[e])]), nodes[e + 1] - nodes[e])[0][0]
    full = np.zeros((2 * nodes.size, 1))
    full[disc.free, 0] = scipy.linalg.solve(disc.K, load[disc.free], assume_a="pos")
    return evaluate(nodes, full, np.asarray(x, float))[0][:, 0]


def modes(beam: Beam, n_modes: int | None = None, *, per_span: int = 100) -> ModalBasis:
    """The :class:`ModalBasis` of ``beam``: ``n_modes`` modes, or (``None``) every mode up to EN 1991-2's
    cut-off (at most :data:`MAX_MODES`); ``per_span`` elements per span (cubic elements: frequencies
    converge as h⁴); the tables at four points per element."""
    return solve(beam, n_modes, per_span)[0]


MAX_MODES = 64


def solve(beam: Beam, n_modes, per_span: int, max_modes: int = MAX_MODES):
    """``(ModalBasis, Discretisation, nodal shapes (2·nodes, n))``."""
    disc = discretise(beam, per_span)
    nodes, free, Kf, Mf = disc.nodes, disc.free, disc.K, disc.M
    dofs = int(free.sum())
    if n_modes is not None:
        n_modes = check_int("n_modes", n_modes, lower=1, upper=dofs)
    f, vec = lowest(Kf, Mf, max(3, n_modes or 0, min(8, dofs)))
    f_cut = float(en1991.mode_cutoff(f[0], f[2])) if f.size >= 3 else np.inf
    count = n_modes
    while count is None:
        if f[-1] > f_cut or f.size >= min(max_modes, dofs):
            count = int(np.searchsorted(f, f_cut * (1 + 1e-12), side="right"))
        else:
            f, vec = lowest(Kf, Mf, min(2 * f.size, max_modes, dofs))
    full = np.zeros((2 * nodes.size, count))
    full[free] = vec[:, :count]
    # sign: the first nonzero deflection of each shape positive (a deterministic basis)
    w = full[0::2]
    lead = w[np.argmax(np.abs(w) > 1e-9 * np.abs(w).max(axis=0), axis=0), np.arange(count)]
    full = full * np.sign(lead)[None, :]
    grid, tables = _tabulate(nodes, full)
    zeta = np.broadcast_to(np.asarray(beam.zeta, float), (count,)) if np.ndim(beam.zeta) == 0 else \
        np.asarray(beam.zeta, float)[:count]
    if zeta.shape != (count,):
        raise ValueError(f"Beam.zeta must be one number or one per mode (at least {count}), got {np.shape(beam.zeta)}")
    return ModalBasis(f[:count], grid, *tables, f_cut, np.array(zeta)), disc, full


def modal_bridge(beam: Beam, n_modes: int | None = None, *, per_span: int = 100, grid: int | None = None,
                 reference: float | None = None, static_correction: bool = False) -> ModalBridge:
    """A :class:`~vbi_jax.bridge.ModalBridge` of ``beam``'s :func:`modes` for :func:`vbi_jax.simulate`,
    :func:`~vbi_jax.sweep` and the tuner: the shapes, slopes and curvatures on an even grid of ``grid``
    points (default 40 per element: linear interpolation between them is within 1e-6 of the elements'
    cubics), the damping ratios ``beam.zeta``; ``reference`` [m]: where ``midspan`` is taken (default: the
    middle of the first span).  ``static_correction``: tabulate the reference's :func:`influence_line` too,
    so that ``midspan`` adds the static share of the modes the run leaves out (the mode-acceleration
    method, :func:`vbi_jax.bridge.truncation_share`)."""
    basis, disc, full = solve(beam, n_modes, per_span)
    nodes = disc.nodes
    G = 40 * (nodes.size - 1) + 1 if grid is None else check_int("grid", grid, lower=2, upper=10**6)
    x = np.linspace(0.0, beam.length, G)
    tables = evaluate(nodes, full, x)
    ref = beam.spans[0] / 2 if reference is None else float(reference)
    check_real("reference", ref, lower=0.0, upper=beam.length)
    return ModalBridge(L=beam.length, omega=2 * np.pi * basis.frequencies, zeta=basis.zeta, phi=tables[0],
                       dphi=tables[1], ddphi=tables[2], reference=ref,
                       influence=influence_line(disc, ref, x) if static_correction else None)


def evaluate(nodes, full, x):
    """The shapes, slopes and curvatures (3 × (len(x), n)) at ``x`` from each element's Hermite cubic."""
    e = np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, nodes.size - 2)
    l = nodes[e + 1] - nodes[e]
    xi = (x - nodes[e]) / l
    out = []
    q = np.stack([full[2 * e + k] for k in range(4)], axis=1)  # (len(x), 4, n)
    for B in hermite(xi, l):  # (len(x), 4) each
        out.append(np.einsum("pk,pkn->pn", B, q))
    return tuple(out)


def lowest(K, M, count: int):
    """The ``count`` lowest modes of ``K φ = ω² M φ``: frequencies [Hz] ascending and M-normalised vectors.

    Solved as ``M φ = (1/ω²) K φ`` for its largest eigenvalues: the Cholesky factor of K then carries
    the low modes to full relative precision (a direct solve of (K, M) loses ~ε·κ on them: 1e-6 at 100
    elements per span).  A K that is not positive definite, or whose lowest ω² is at rounding level, is a
    mechanism."""
    N = K.shape[0]
    try:
        mu, vec = scipy.linalg.eigh(M, K, subset_by_index=(N - count, N - 1))
    except np.linalg.LinAlgError:
        mu = np.zeros(1)
    scale = float(np.max(np.diag(K) / np.diag(M)))  # ~ the highest mode's ω²: rounding leaves a rigid-body
    if mu.min() <= 0 or 1.0 / mu.max() < 1e-13 * scale:  # mode at ~1e-16 × this, a real one far above 1e-13 ×
        raise ValueError("Beam.supports do not hold the bridge: it has a rigid-body motion (a mechanism); add a "
                         "support or make one fixed or rotationally stiff")
    mu, vec = mu[::-1], vec[:, ::-1]
    vec = vec / np.sqrt(np.einsum("ij,ik,kj->j", vec, M, vec))[None, :]
    return np.sqrt(1.0 / mu) / (2 * np.pi), vec


def _tabulate(nodes, full):
    """The shapes and derivatives at four points per element (and the last node), by :func:`evaluate`."""
    l = np.diff(nodes)
    grid = np.append((nodes[:-1, None] + np.arange(4)[None, :] / 4 * l[:, None]).ravel(), nodes[-1])
    return grid, evaluate(nodes, full, grid)

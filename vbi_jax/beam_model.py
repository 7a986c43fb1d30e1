"""A :class:`~vbi_jax.fe_beam.Beam`'s finite-element model as a differentiable function of its stiffness
(issue 21, part 2): damage location, extent and severity, EI per segment and spring-support stiffness are
pytree leaves, and ``jax.grad``/``jax.jacfwd`` go through the eigen-solve into the mode tables the rollout
reads.

:func:`model` discretises the beam once (numpy, at set-up): the mesh, every element's stiffness and mass
(:func:`vbi_jax.fe_beam.element_matrices`), the supports, and the Hermite maps from nodal DOFs to the
tables' grid.  :func:`modal_bridge` then builds a :class:`~vbi_jax.ModalBridge` from
:class:`Stiffness` parameters in JAX:

* each element's stiffness is scaled by its segment's factor and, for every damage region
  ``[c − w/2, c + w/2]``, by ``1 − fraction × overlap`` (``overlap``: the element's share of the region,
  its edges spread over one element so that it is C¹ in ``c`` and ``w``: the location has a continuous
  gradient, and the region's integral ``fraction × w`` is kept exactly);
* ``K φ = ω² M φ`` is solved as :func:`vbi_jax.fe_beam.lowest` does, through the Cholesky factor of K
  (``jnp.linalg.cholesky``, then ``jnp.linalg.eigh``: both differentiable while the modes stay distinct,
  which a beam's are);
* each shape's sign follows the as-built shape (``sign(φ_refᵀ M φ)``), so a mode keeps its sign as the
  parameters move.

>>> import vbi_jax as vj
>>> from vbi_jax import beam_model, fe_beam
>>> fe = beam_model.model(fe_beam.Beam(spans=(20.0, 20.0), EI=2.4e10, mu=15e3), n_modes=2, per_span=20)
>>> f = beam_model.frequencies(fe, beam_model.damaged(fe, center=10.0, width=2.0, fraction=0.2))
>>> tuple(round(float(x), 3) for x in f / beam_model.frequencies(fe, beam_model.as_built(fe)))
(0.988, 0.992)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import fe_beam
from .bridge import ModalBridge
from .pytree import pytree_dataclass, static_field
from .validate import check_int, check_real, is_concrete


@pytree_dataclass
class Stiffness:
    """The differentiable parameters of a :class:`Model` (SI units; every field a leaf).

    Attributes:
      segments: (S,) EI factors, one per segment of the model (1: as built).
      center, width: (D,) damage regions' centres and extents [m]; fraction: (D,) the stiffness lost in
        each, ``0 ≤ fraction < 1`` (D = 0: no damage).
      springs: (P,) the stiffness of the beam's finite support springs [N/m or N·m/rad], in the order of
        ``Model.spring_dofs``.
    """

    segments: Any
    center: Any
    width: Any
    fraction: Any
    springs: Any

    def __post_init__(self) -> None:
        if not is_concrete(self):
            return
        check_real("Stiffness.segments", self.segments, lower=0.0, lower_open=True)
        check_real("Stiffness.width", self.width, lower=0.0, lower_open=True)
        check_real("Stiffness.fraction", self.fraction, lower=0.0, upper=1.0, upper_open=True)
        check_real("Stiffness.springs", self.springs, lower=0.0)
        if not np.shape(self.center) == np.shape(self.width) == np.shape(self.fraction):
            raise ValueError(f"Stiffness.center, width and fraction must have one entry per damage region, got "
                             f"shapes {np.shape(self.center)}, {np.shape(self.width)}, {np.shape(self.fraction)}")


@pytree_dataclass
class Model:
    """A beam discretised once (build it with :func:`model`): a pytree, so that a jitted function takes it
    as an argument (its tables are megabytes: as constants of the compiled program they would slow the
    compilation down).

    ``nodes`` (N,) [m]; ``stiffness`` (E, 4, 4) the elements' stiffness as built; ``segment`` (E,) each
    element's segment; ``free`` (F,) the unconstrained DOFs; ``spring_dofs`` (P,) where the support springs
    act (indices into the F free DOFs) and ``springs`` (P,) their as-built stiffness; ``free_mass`` (F, F)
    the consistent mass on the free DOFs; ``tables`` (3, G, F) the maps from free DOFs to the shapes, slopes
    and curvatures on the grid; ``reference_shapes`` (F, n) the as-built modes (for the signs); ``zeta``
    (n,) modal damping ratios.  Static: ``n_segments``, ``edge`` [m] (:data:`EDGE` of the longest element: how far a
    damage region's edges are spread, :func:`element_factors`), ``n_modes``, ``L`` [m], ``reference`` [m] (where
    ``midspan`` is taken)."""

    nodes: Any
    stiffness: Any
    segment: Any
    free: Any
    spring_dofs: Any
    springs: Any
    free_mass: Any
    tables: Any
    reference_shapes: Any
    zeta: Any
    n_segments: int = static_field(default=1)
    edge: float = static_field(default=1.0)
    n_modes: int = static_field(default=1)
    L: float = static_field(default=1.0)
    reference: float = static_field(default=0.5)


def model(beam: fe_beam.Beam, n_modes: int | None = None, *, per_span: int = 40, segments: int | None = None,
          grid: int | None = None, reference: float | None = None) -> Model:
    """Discretise ``beam`` (its own damage included as built) for :func:`modal_bridge`.

    ``n_modes``: the modes to keep (``None``: EN 1991-2's cut-off, as :func:`vbi_jax.fe_beam.modes`);
    ``per_span`` elements per span; ``segments``: equal-length pieces of the bridge with one EI factor each
    (default one per span); ``grid``: points of the tables (default 40 per element, as
    :func:`vbi_jax.fe_beam.modal_bridge`); ``reference`` [m]: where ``midspan`` is taken (default the
    middle of the first span)."""
    basis, disc, full = fe_beam.solve(beam, n_modes, per_span)
    nodes = disc.nodes
    free_index = np.flatnonzero(disc.free)
    n_seg = len(beam.spans) if segments is None else check_int("segments", segments, lower=1, upper=nodes.size - 1)
    middle = (nodes[:-1] + nodes[1:]) / 2
    if segments is None:
        segment = np.clip(np.searchsorted(beam.ends, middle, side="right") - 1, 0, len(beam.spans) - 1)
    else:
        segment = np.minimum((middle / beam.length * n_seg).astype(int), n_seg - 1)
    G = 40 * (nodes.size - 1) + 1 if grid is None else check_int("grid", grid, lower=2, upper=10**6)
    x = np.linspace(0.0, beam.length, G)
    unit = np.eye(2 * nodes.size)[:, free_index]  # each free DOF's unit vector in the full numbering
    tables = np.stack(fe_beam.evaluate(nodes, unit, x))  # (3, G, F)
    ref = beam.spans[0] / 2 if reference is None else float(reference)
    check_real("reference", ref, lower=0.0, upper=beam.length)
    return Model(nodes, disc.stiffness, segment, free_index, np.searchsorted(free_index, disc.spring_dofs), disc.springs,
                 disc.M, tables, full[free_index], basis.zeta, n_segments=n_seg,
                 edge=float(np.max(np.diff(nodes))) * EDGE,
                 n_modes=int(basis.frequencies.size), L=float(beam.length), reference=ref)


def as_built(fe: Model, dtype=np.float64) -> Stiffness:
    """The parameters of the beam as built: every segment factor 1, no damage, the springs as given."""
    empty = np.zeros(0, dtype)
    springs = np.asarray(fe.springs, dtype) if is_concrete(fe.springs) else jnp.asarray(fe.springs, dtype)
    return Stiffness(np.ones(fe.n_segments, dtype), empty, empty, empty, springs)


def damaged(fe: Model, center, width, fraction) -> Stiffness:
    """:func:`as_built` with damage regions: ``center``, ``width`` [m] and ``fraction``, each one number or
    (D,) (concrete numbers are checked against the bridge's extent)."""
    center, width, fraction = (jnp.atleast_1d(jnp.asarray(v, float)) for v in (center, width, fraction))
    if is_concrete((center, width)):
        c, w = np.asarray(center), np.asarray(width)
        if np.any(c - w / 2 < 0) or np.any(c + w / 2 > fe.L):
            raise ValueError(f"damage [center ± width/2] must lie on the bridge [0, {fe.L:g}] m, got centres "
                             f"{c.tolist()} and widths {w.tolist()}")
    return dataclasses.replace(as_built(fe), center=center, width=width, fraction=fraction)


EDGE = 0.1
"""How far a damage region's edges are spread, in elements (:func:`element_factors`): enough for a
continuous gradient, little enough to change the frequencies' drop by under 1 % at 40 elements per span
(tests/test_beam_model.py)."""


def _ramp_integral(x, h):
    """``∫₋∞ˣ H(u) du`` of the ramp ``H`` rising from 0 to 1 over ``[−h/2, h/2]`` (C¹ in ``x``)."""
    return jnp.where(x < -h / 2, 0.0, jnp.where(x > h / 2, x, (x + h / 2) ** 2 / (2 * h)))


def element_factors(fe: Model, params: Stiffness):
    """Each element's stiffness factor (E,): its segment's factor times ``Π (1 − fraction × overlap)``,
    ``overlap`` the element's mean of the region's indicator with its edges spread over one element
    (:attr:`Model.edge`): C¹ in the centre and width, so Gauss–Newton sees no kinks where an edge crosses
    a node."""
    a, b = fe.nodes[:-1][None, :], fe.nodes[1:][None, :]
    factor = jnp.asarray(params.segments)[jnp.asarray(fe.segment)]
    lo = (params.center - params.width / 2)[:, None]
    hi = (params.center + params.width / 2)[:, None]
    h = fe.edge
    inside = (_ramp_integral(b - lo, h) - _ramp_integral(a - lo, h)) - (_ramp_integral(b - hi, h) -
                                                                          _ramp_integral(a - hi, h))
    return factor * jnp.prod(1.0 - params.fraction[:, None] * inside / (b - a), axis=0)


def eigen(fe: Model, params: Stiffness):
    """The lowest ``fe.n_modes`` modes for ``params``: ``ω`` (n,) [rad/s] and the mass-normalised shapes on
    the free DOFs (F, n)."""
    factors = element_factors(fe, params)
    K = jnp.zeros((2 * fe.nodes.size,) * 2, factors.dtype).at[fe_beam.element_index(fe.nodes.size - 1)].add(
        factors[:, None, None] * jnp.asarray(fe.stiffness))[fe.free][:, fe.free]
    K = K.at[fe.spring_dofs, fe.spring_dofs].add(jnp.asarray(params.springs))
    M = jnp.asarray(fe.free_mass)
    chol = jnp.linalg.cholesky(K)
    half = jax.scipy.linalg.solve_triangular(chol, M, lower=True)  # C = L⁻¹ M L⁻ᵀ, symmetric
    C = jax.scipy.linalg.solve_triangular(chol, half.T, lower=True)
    mu, vec = jnp.linalg.eigh((C + C.T) / 2)
    n = fe.n_modes
    mu, vec = mu[::-1][:n], vec[:, ::-1][:, :n]  # the largest 1/ω²: the lowest modes
    shapes = jax.scipy.linalg.solve_triangular(chol.T, vec, lower=False) / jnp.sqrt(mu)[None, :]
    sign = jnp.sign(jnp.einsum("fn,fg,gn->n", jnp.asarray(fe.reference_shapes), M, jax.lax.stop_gradient(shapes)))
    return 1.0 / jnp.sqrt(mu), shapes * jnp.where(sign == 0, 1.0, sign)[None, :]


def frequencies(fe: Model, params: Stiffness):
    """The natural frequencies (n,) [Hz] for ``params``."""
    return eigen(fe, params)[0] / (2 * np.pi)


def modal_bridge(fe: Model, params: Stiffness) -> ModalBridge:
    """The :class:`~vbi_jax.ModalBridge` of ``fe`` with ``params``: differentiable in every leaf of
    ``params`` (jit it, or call it inside a jitted loss)."""
    omega, shapes = eigen(fe, params)
    phi, dphi, ddphi = (jnp.asarray(t) @ shapes for t in fe.tables)
    return ModalBridge(L=fe.L, omega=omega, zeta=jnp.asarray(fe.zeta, omega.dtype), phi=phi, dphi=dphi,
                       ddphi=ddphi, reference=fe.reference)

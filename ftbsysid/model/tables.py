"""Static aerodynamic tables M_phi, M_gamma over (phi, gamma, cmu).

Interpolation (one rule everywhere, the same compiled code in the simulator and here):

* phi and gamma: tensor-product cubic Hermite. The node slopes are those of the
  parabola through the node and its two neighbours (one-sided three-point parabola at
  the ends, the secant for a two-node axis); the cross derivative is the same operator
  applied in both directions. The interpolant is C1, reproduces exactly any data that
  is (at most) quadratic in phi times quadratic in gamma, and is local (4 x 4 nodes).
* cmu: piecewise linear, so the relay-like blowing curves do not overshoot.
* Beyond the axes: in phi and gamma the interpolant continues linearly with the edge
  slope (value and slope continuous, so still C1); in cmu the value is clamped to the
  end nodes. ``covers`` tells whether a point is inside the measured box.
* A single-node axis means "no dependence" on that variable.

``M_AS(phi, gamma)`` is the value at cmu = 0 (a node, so exact), and the blowing
increments are ``F = value(cmu) - value(0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from . import kernel


class PackedTables(NamedTuple):
    """Plain arrays the compiled kernel reads (layout: ``ftbsysid.model.kernel.layout``).

    Attributes
    ----------
    phi, gamma, cmu : ndarray
        Axes [rad], [rad], [-].
    coef : ndarray
        (n_phi, n_gamma, n_cmu, 2, 4) node data of M_phi and M_gamma: value [N m],
        d/dphi, d/dgamma [N m/rad], d2/dphi dgamma [N m/rad^2].
    k0 : int
        Index of cmu = 0 on the cmu axis.
    """

    phi: np.ndarray
    gamma: np.ndarray
    cmu: np.ndarray
    coef: np.ndarray
    k0: int


def _slope_matrix(ax: np.ndarray) -> np.ndarray:
    """Linear operator giving node slopes from node values (parabola through 3 nodes)."""
    n = ax.size
    d = np.zeros((n, n))
    if n == 1:
        return d
    if n == 2:
        s = 1.0 / (ax[1] - ax[0])
        d[:, 0], d[:, 1] = -s, s
        return d
    h = np.diff(ax)
    for i in range(1, n - 1):
        h0, h1 = h[i - 1], h[i]
        # d = (h1 s0 + h0 s1) / (h0 + h1), s0, s1 the secants left and right
        d[i, i - 1] = -h1 / (h0 * (h0 + h1))
        d[i, i] = (h1 - h0) / (h0 * h1)
        d[i, i + 1] = h0 / (h1 * (h0 + h1))
    h0, h1 = h[0], h[1]
    # slope at x0 of the parabola through x0, x1, x2: ((2h0 + h1) s0 - h0 s1) / (h0 + h1)
    d[0, 0] = -(2 * h0 + h1) / (h0 * (h0 + h1))
    d[0, 1] = (h0 + h1) / (h0 * h1)
    d[0, 2] = -h0 / (h1 * (h0 + h1))
    h0, h1 = h[-2], h[-1]
    # slope at x_n: ((2h1 + h0) s1 - h1 s0) / (h0 + h1)
    d[-1, -3] = h1 / (h0 * (h0 + h1))
    d[-1, -2] = -(h0 + h1) / (h0 * h1)
    d[-1, -1] = (2 * h1 + h0) / (h1 * (h0 + h1))
    return d


def _axis(name: str, a: Any) -> np.ndarray:
    arr = np.array(a, dtype=np.float64).reshape(-1)
    if arr.size == 0:
        raise ValueError(f"axis {name} is empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"axis {name} has non-finite values")
    if arr.size > 1 and not np.all(np.diff(arr) > 0):
        raise ValueError(f"axis {name} must be strictly increasing")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class StaticTables:
    """Total static aerodynamic moments about P' on a (phi, gamma, cmu) grid.

    Attributes
    ----------
    phi : ndarray
        Roll axis [rad], strictly increasing (length 1 allowed).
    gamma : ndarray
        Gamma axis [rad], strictly increasing (length 1 allowed).
    cmu : ndarray
        Signed blowing axis [-] (``cmu_right - cmu_left``), strictly increasing, must
        contain 0 exactly.
    M_phi, M_gamma : ndarray
        Shape (n_phi, n_gamma, n_cmu): total static moment at that attitude and
        blowing [N m].
    """

    phi: np.ndarray
    gamma: np.ndarray
    cmu: np.ndarray
    M_phi: np.ndarray
    M_gamma: np.ndarray

    def __post_init__(self) -> None:
        phi = _axis("phi", self.phi)
        gamma = _axis("gamma", self.gamma)
        cmu = _axis("cmu", self.cmu)
        if not np.any(cmu == 0.0):
            raise ValueError("the cmu axis must contain 0 (the no-blowing slice)")
        shape = (phi.size, gamma.size, cmu.size)
        vals = []
        for name in ("M_phi", "M_gamma"):
            v = np.array(getattr(self, name), dtype=np.float64)
            if v.shape != shape:
                raise ValueError(f"{name} has shape {v.shape}, expected {shape}")
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{name} has non-finite values")
            v.setflags(write=False)
            vals.append(v)
        object.__setattr__(self, "phi", phi)
        object.__setattr__(self, "gamma", gamma)
        object.__setattr__(self, "cmu", cmu)
        object.__setattr__(self, "M_phi", vals[0])
        object.__setattr__(self, "M_gamma", vals[1])

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_function(
        cls,
        f: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
        phi: Any,
        gamma: Any,
        cmu: Any,
    ) -> "StaticTables":
        """Sample a vectorised ``f(phi, gamma, cmu) -> (M_phi, M_gamma)`` on the grid.

        Parameters
        ----------
        f : callable
            Called once with three broadcastable 'ij'-meshgrid arrays [rad, rad, -];
            returns the two moments [N m] (broadcastable to the grid).
        phi, gamma, cmu : array_like
            Axes [rad], [rad], [-].
        """
        p, g, c = (np.asarray(a, dtype=float).reshape(-1) for a in (phi, gamma, cmu))
        P, G, C = np.meshgrid(p, g, c, indexing="ij")
        m1, m2 = f(P, G, C)
        shape = P.shape
        return cls(p, g, c, np.broadcast_to(m1, shape).copy(), np.broadcast_to(m2, shape).copy())

    @classmethod
    def linear(
        cls,
        C_phi: float,
        C_gamma: float,
        D_phi: float,
        D_gamma: float,
        C_B: float = 0.0,
        D_B: float = 0.0,
        phi_E: float = 0.0,
        gamma_E: float = 0.0,
        phi: Any = None,
        gamma: Any = None,
        cmu: Any = None,
    ) -> "StaticTables":
        """Table of the linear model (paper Eqs. 12 and 15).

        ``M_phi = C_phi (phi - phi_E) + C_gamma (gamma - gamma_E) + C_B cmu`` and
        ``M_gamma = D_phi (phi - phi_E) + D_gamma (gamma - gamma_E) + D_B cmu``. The
        interpolation reproduces it exactly everywhere in phi and gamma (linear
        continuation beyond the axes) and inside the cmu axis (clamped beyond).

        Parameters
        ----------
        C_phi, C_gamma, D_phi, D_gamma : float
            Static derivatives [N m/rad].
        C_B, D_B : float
            Blowing slopes [N m].
        phi_E, gamma_E : float
            Equilibrium [rad].
        phi, gamma, cmu : array_like, optional
            Axes; defaults -110..110 deg by 10 deg, -35..35 deg by 5 deg, and
            [-0.1, 0, 0.1] (so the cmu clamp lies beyond any realistic blowing).
        """
        phi = np.radians(np.arange(-110.0, 110.1, 10.0)) if phi is None else phi
        gamma = np.radians(np.arange(-35.0, 35.1, 5.0)) if gamma is None else gamma
        cmu = np.array([-0.1, 0.0, 0.1]) if cmu is None else cmu

        def f(p, g, c):
            return (C_phi * (p - phi_E) + C_gamma * (g - gamma_E) + C_B * c,
                    D_phi * (p - phi_E) + D_gamma * (g - gamma_E) + D_B * c)

        return cls.from_function(f, phi, gamma, cmu)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "StaticTables":
        """Inverse of :meth:`to_dict`."""
        return cls(np.asarray(d["phi"]), np.asarray(d["gamma"]), np.asarray(d["cmu"]),
                   np.asarray(d["M_phi"]), np.asarray(d["M_gamma"]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (nested lists of floats, with units)."""
        return {
            "phi": self.phi.tolist(),
            "gamma": self.gamma.tolist(),
            "cmu": self.cmu.tolist(),
            "M_phi": self.M_phi.tolist(),
            "M_gamma": self.M_gamma.tolist(),
            "units": {"phi": "rad", "gamma": "rad", "cmu": "1", "M_phi": "N m",
                      "M_gamma": "N m"},
        }

    # ------------------------------------------------------------------ packing

    @cached_property
    def _packed(self) -> PackedTables:
        dp = _slope_matrix(self.phi)
        dg = _slope_matrix(self.gamma)
        coef = np.empty((self.phi.size, self.gamma.size, self.cmu.size, 2, 4))
        for q, v in enumerate((self.M_phi, self.M_gamma)):
            # slopes along phi (the first axis) and along gamma (the second, per phi node)
            fp = (dp @ v.reshape(v.shape[0], -1)).reshape(v.shape)
            fg = np.matmul(dg, v)
            fpg = np.matmul(dg, fp)
            coef[..., q, 0] = v
            coef[..., q, 1] = fp
            coef[..., q, 2] = fg
            coef[..., q, 3] = fpg
        coef.setflags(write=False)
        k0 = int(np.flatnonzero(self.cmu == 0.0)[0])
        return PackedTables(self.phi, self.gamma, self.cmu, coef, k0)

    def packed(self) -> PackedTables:
        """The arrays the compiled simulator takes: axes, node data and index of cmu=0.

        ``coef`` has shape (n_phi, n_gamma, n_cmu, 2, 4): for M_phi (0) and M_gamma (1)
        the node value, d/dphi, d/dgamma, d2/dphi dgamma. Computed once per table.
        """
        return self._packed

    # ------------------------------------------------------------------ evaluation

    def _eval(self, phi: Any, gamma: Any, cmu: Any) -> tuple[np.ndarray, tuple[int, ...]]:
        p, g, c = np.broadcast_arrays(np.asarray(phi, dtype=float),
                                      np.asarray(gamma, dtype=float),
                                      np.asarray(cmu, dtype=float))
        shape = p.shape
        out = np.empty((p.size, 10))
        pk = self._packed
        kernel.eval_points(pk.phi, pk.gamma, pk.cmu, pk.coef, pk.k0,
                            np.ascontiguousarray(p).reshape(-1),
                            np.ascontiguousarray(g).reshape(-1),
                            np.ascontiguousarray(c).reshape(-1), out)
        return out, shape

    def evaluate(self, phi: Any, gamma: Any, cmu: Any = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Total static moments (M_phi, M_gamma) [N m] at (phi [rad], gamma [rad], cmu [-]).

        Inputs broadcast; outputs have the broadcast shape.
        """
        out, shape = self._eval(phi, gamma, cmu)
        return out[:, 0].reshape(shape), out[:, 1].reshape(shape)

    def M_AS(self, phi: Any, gamma: Any) -> tuple[np.ndarray, np.ndarray]:
        """Static moments without blowing (M_phi^AS, M_gamma^AS) [N m]."""
        out, shape = self._eval(phi, gamma, 0.0)
        return out[:, 6].reshape(shape), out[:, 7].reshape(shape)

    def F(self, phi: Any, gamma: Any, cmu: Any) -> tuple[np.ndarray, np.ndarray]:
        """Blowing increments (F1, F2) = value(cmu) - value(0) [N m]."""
        out, shape = self._eval(phi, gamma, cmu)
        return out[:, 8].reshape(shape), out[:, 9].reshape(shape)

    def gradient(self, phi: Any, gamma: Any, cmu: Any = 0.0) -> np.ndarray:
        """Attitude derivatives of the total static moments at cmu [N m/rad].

        Returns
        -------
        ndarray
            Shape (..., 2, 2): ``[[dM_phi/dphi, dM_phi/dgamma], [dM_gamma/dphi,
            dM_gamma/dgamma]]`` of the interpolant (analytic, not finite differences).
        """
        out, shape = self._eval(phi, gamma, cmu)
        return out[:, 2:6].reshape(shape + (2, 2))

    def covers(self, phi: Any, gamma: Any, cmu: Any = 0.0) -> np.ndarray:
        """True where (phi, gamma, cmu) lies inside the axes' ranges (no extrapolation)."""
        p, g, c = np.broadcast_arrays(np.asarray(phi, dtype=float),
                                      np.asarray(gamma, dtype=float),
                                      np.asarray(cmu, dtype=float))
        return ((p >= self.phi[0]) & (p <= self.phi[-1])
                & (g >= self.gamma[0]) & (g <= self.gamma[-1])
                & (c >= self.cmu[0]) & (c <= self.cmu[-1]))

    def cmu_slices(self, levels: Any) -> "StaticTables":
        """The table on the cmu levels ``levels`` (indices into ``cmu``, increasing, the
        no-blowing one among them) alone.

        Interpolation in cmu is piecewise linear between neighbouring levels, and the
        packed node data of a level depend on that level alone, so at any cmu whose two
        neighbouring levels are both kept (:func:`cmu_levels_read`) this table is the
        full one bit for bit, for a fraction of the memory and packing.
        """
        k = np.asarray(levels, dtype=np.int64)
        if k.size == self.cmu.size:
            return self
        return StaticTables(self.phi, self.gamma, self.cmu[k], self.M_phi[:, :, k], self.M_gamma[:, :, k])


def cmu_levels_read(cax: np.ndarray, ranges: Sequence[tuple[float, float]]) -> np.ndarray:
    """The indices of the levels of the cmu axis ``cax`` that the interpolant reads for
    every cmu in the intervals ``ranges`` [(lo, hi), ...] [-], and the no-blowing level.

    The rule of ``kernel.cmu_weights``: cmu is clamped to the axis, and the value at cmu
    is read from the two levels around it (the last two at or beyond the end).
    """
    cax = np.asarray(cax, float)
    n = cax.size
    keep = set(np.flatnonzero(cax == 0.0).tolist())
    if n == 1:
        return np.zeros(1, np.int64)

    def left(c: float) -> int:
        cc = min(max(c, cax[0]), cax[-1])
        return int(min(max(np.searchsorted(cax, cc, side="right") - 1, 0), n - 2))

    for lo, hi in ranges:
        keep.update(range(left(float(lo)), left(float(hi)) + 2))
    return np.array(sorted(keep), np.int64)

"""The plant a controller is designed for: parameters read from a fit document.

A *fit document* is any of

* one fit's ``--json`` output (schema ``ftbsysid.fit/1``: ``ftbsysid fit-free``,
  ``fit-step``, ``static``),
* the ``identify`` document (``results.json`` of ``ftbsysid demo`` / ``report --json``:
  ``{"static": fit, "step": fit, "free": fit}``), whose parts are merged (free over step
  over static),
* a parameter file written by hand in the same schema, only ``parameters`` required,
  e.g. the paper's Tables 1 and 2: ``{"parameters": {"tau_phi": 0.035, ...,
  "C_B": 0.28, "D_B": 5.05, "C_mu0": 0.01}}`` (plain numbers or ``{"value", "stderr"}``).

What the document does not give is taken from the paper's Tables 1 and 2 and listed in
:attr:`ControlPlant.defaulted` (the rig constants I_Mx ... k_G are bench values a free fit
does not estimate).

The nonlinear closed-loop prediction needs static tables. In order of preference: tables
passed by the caller (``ftbsysid static -o static.h5``), tables inside the document
(``extra.tables``), else tables built from the document's linear derivatives and a relay
characteristic of the blowing (:func:`relay_tables`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ftbsysid.model import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    LinearBlowing,
    ModelParams,
    StaticTables,
    find_equilibrium,
    linear_matrices,
    linearise,
)

#: Names of :class:`~ftbsysid.model.LinearBlowing` (Table 2).
BLOWING_NAMES: tuple[str, ...] = ("C_phi", "C_gamma", "D_phi", "D_gamma", "C_mu0", "C_B", "D_B")
#: Inversion point of the flow asymmetry under asymmetric blowing (model.md) [-].
CMU_INVERSION = 0.0045


class BadFitFile(ValueError):
    """A fit document that cannot be used: the message names file and field."""

    def __init__(self, path: str, field_: str, reason: str) -> None:
        super().__init__(f"{path}: {field_}: {reason}")
        self.path = path
        self.field = field_
        self.reason = reason


@dataclass(frozen=True)
class RelayBlowing:
    """Relay-plus-slope characteristic of one blowing increment against dC_mu (Eq. 14).

    Attributes
    ----------
    D : float
        Relay amplitude: half the jump between blowing C_mu0 left and right [N m].
    m : float
        Slope beyond C_mu0 [N m].
    """

    D: float
    m: float


@dataclass(frozen=True, eq=False)
class ControlPlant:
    """Everything a controller design needs about the rig.

    Attributes
    ----------
    params : ModelParams
        Dynamic parameters (model.md names) [SI].
    blowing : LinearBlowing
        Static derivatives and describing-function gains (Table 2).
    phi_E, gamma_E : float
        Static equilibrium without blowing [rad].
    amplitude : float
        Input amplitude at which C_B, D_B are describing-function gains [-].
    tables : StaticTables or None
        Static tables for the nonlinear prediction (None: use :meth:`nonlinear_tables`).
    relay : dict or None
        ``{"M_phi": RelayBlowing, "M_gamma": RelayBlowing}`` when the document gives
        the relay split (the static fit's ``extra.blowing``).
    sigma : dict
        One-sigma uncertainty of each parameter that has one [SI].
    cov_names : tuple of str
        Parameters of ``cov`` (those with a sigma, not fixed).
    cov : ndarray or None
        Their covariance (the documents' correlations where given, independent across
        documents and for parameters without a correlation entry).
    defaulted : tuple of str
        Parameters taken from the paper's tables because the document lacks them.
    source : str
        Where it came from (file name).
    warnings : tuple of str
    """

    params: ModelParams
    blowing: LinearBlowing
    phi_E: float = 0.0
    gamma_E: float = 0.0
    amplitude: float = 0.01
    tables: StaticTables | None = None
    relay: Mapping[str, RelayBlowing] | None = None
    sigma: Mapping[str, float] = field(default_factory=dict)
    cov_names: tuple[str, ...] = ()
    cov: np.ndarray | None = None
    defaulted: tuple[str, ...] = ()
    source: str = ""
    warnings: tuple[str, ...] = ()

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """A (8, 8) and B (8,) of model.md's linearised model."""
        return linear_matrices(self.params, self.blowing)

    def nonlinear_tables(self) -> tuple[StaticTables, str]:
        """Tables for the nonlinear prediction and a note on where they came from."""
        if self.tables is not None:
            return self.tables, "static tables"
        relay = self.relay
        note = "linear static moments with the relay characteristic of the fit document"
        if relay is None:
            # Nothing tells the jump from the slope: the purest relay with the same
            # describing-function gain at the design amplitude (m = 0).
            k = math.pi * self.amplitude / 4.0
            relay = {"M_phi": RelayBlowing(self.blowing.C_B * k, 0.0),
                     "M_gamma": RelayBlowing(self.blowing.D_B * k, 0.0)}
            note = ("linear static moments and a pure relay (m = 0) with the describing-function "
                    f"gains C_B, D_B at amplitude {self.amplitude:g}")
        return relay_tables(self.blowing, relay, self.phi_E, self.gamma_E), note

    def with_params(self, params: ModelParams, blowing: LinearBlowing) -> "ControlPlant":
        """A copy with other parameter values (robustness draws)."""
        return ControlPlant(params=params, blowing=blowing, phi_E=self.phi_E, gamma_E=self.gamma_E,
                            amplitude=self.amplitude, tables=self.tables, relay=self.relay,
                            source=self.source)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe summary (parameter values, sigma, what was defaulted)."""
        names = FREE_AND_RIG + BLOWING_NAMES
        vals = {**self.params.to_dict(), **self.blowing.to_dict()}
        return {
            "source": self.source,
            "parameters": {n: {"value": float(vals[n]), "stderr": self.sigma.get(n)} for n in names},
            "phi_E": self.phi_E, "gamma_E": self.gamma_E, "amplitude": self.amplitude,
            "relay": None if self.relay is None else {k: {"D": v.D, "m": v.m} for k, v in self.relay.items()},
            "tables": "given" if self.tables is not None else "built from the linear model",
            "defaulted": list(self.defaulted),
            "uncertain": list(self.cov_names),
            "warnings": list(self.warnings),
        }


FREE_AND_RIG: tuple[str, ...] = tuple(n for n in ModelParams.names() if n not in ("phi_limit", "gamma_limit"))


def relay_tables(blowing: LinearBlowing, relay: Mapping[str, RelayBlowing], phi_E: float = 0.0,
                 gamma_E: float = 0.0, cmu_max: float = 0.1) -> StaticTables:
    """Static tables of the linear moments plus a relay-like blowing characteristic.

    ``M^AS`` is linear with the derivatives of ``blowing`` about (phi_E, gamma_E). Each
    increment F(C_mu) is odd in C_mu, zero up to the inversion point (model.md: C_mu about
    0.0045), reaches ``D`` at C_mu0 and grows with slope ``m`` beyond (piecewise linear in
    C_mu, as the simulator interpolates): under the scheme ``C_mu = sign(u)(C_mu0 + |u|)``
    this is exactly the relay of amplitude D plus slope m of paper Eq. 14.

    Parameters
    ----------
    blowing : LinearBlowing
        Derivatives [N m/rad] and C_mu0 [-].
    relay : mapping
        ``{"M_phi": RelayBlowing, "M_gamma": RelayBlowing}`` [N m].
    phi_E, gamma_E : float
        Equilibrium [rad].
    cmu_max : float
        End of the C_mu axis (clamped beyond) [-].
    """
    c0 = blowing.C_mu0
    inv = min(CMU_INVERSION, 0.5 * c0)
    pos = np.array([inv, c0, cmu_max]) if c0 > 0 else np.array([cmu_max])
    cax = np.concatenate([-pos[::-1], [0.0], pos])

    def shape(r: RelayBlowing) -> np.ndarray:
        if c0 <= 0:  # no bias: a plain linear characteristic
            v = np.array([r.m * cmu_max])
        else:
            v = np.array([0.0, r.D, r.D + r.m * (cmu_max - c0)])
        return np.concatenate([-v[::-1], [0.0], v])

    f1, f2 = shape(relay["M_phi"]), shape(relay["M_gamma"])
    b = blowing

    def f(p: np.ndarray, g: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.searchsorted(cax, c[0, 0, :])
        return (b.C_phi * (p - phi_E) + b.C_gamma * (g - gamma_E) + f1[i],
                b.D_phi * (p - phi_E) + b.D_gamma * (g - gamma_E) + f2[i])

    phi = np.radians(np.arange(-110.0, 110.1, 10.0))
    gamma = np.radians(np.arange(-35.0, 35.1, 5.0))
    return StaticTables.from_function(f, phi, gamma, cax)


# ----------------------------------------------------------------------------- reading


def _number(v: Any, path: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadFitFile(path, where, f"expected a number, got {type(v).__name__}")
    x = float(v)
    if not math.isfinite(x):
        raise BadFitFile(path, where, "not a finite number")
    return x


def _parts(doc: Any, path: str) -> list[tuple[str, Mapping[str, Any]]]:
    """The fit documents inside ``doc``, lowest precedence first."""
    if not isinstance(doc, Mapping):
        raise BadFitFile(path, "(root)", "expected a JSON object")
    if "parameters" in doc:
        return [("", doc)]
    parts = [(k, doc[k]) for k in ("static", "step", "free") if isinstance(doc.get(k), Mapping)]
    if not parts:
        raise BadFitFile(path, "parameters", "missing (neither a fit document nor an identify "
                                             "document with static/step/free)")
    return parts


@dataclass
class _Read:
    """What the parts of a fit document give, merged (later parts override earlier ones)."""

    values: dict[str, float] = field(default_factory=dict)
    sigma: dict[str, float] = field(default_factory=dict)
    fixed: set[str] = field(default_factory=set)
    blocks: list[tuple[list[str], np.ndarray]] = field(default_factory=list)
    relay: dict[str, RelayBlowing] | None = None
    tables: StaticTables | None = None
    amplitude: float | None = None
    undetermined: list[str] = field(default_factory=list)


_KNOWN = frozenset(ModelParams.names()) | frozenset(BLOWING_NAMES) | {"phi_E", "gamma_E"}


def _read_parameters(rd: _Read, pars: Any, pre: str, path: str) -> None:
    """The ``parameters`` object of one part: plain numbers or ``{value, stderr, fixed}``."""
    if not isinstance(pars, Mapping):
        raise BadFitFile(path, f"{pre}parameters", "expected an object of name -> value")
    for name, v in pars.items():
        where = f"{pre}parameters.{name}"
        if name not in _KNOWN:
            continue
        if not isinstance(v, Mapping):
            rd.values[name] = _number(v, path, where)
            rd.sigma.pop(name, None)
            continue
        if "value" not in v:
            raise BadFitFile(path, where, "missing 'value'")
        if v["value"] is None:  # a fit that could not determine it (NaN on output)
            rd.undetermined.append(f"{pre}{name}")
            continue
        rd.values[name] = _number(v["value"], path, where + ".value")
        se = v.get("stderr")
        if se is not None:
            s = _number(se, path, where + ".stderr")
            if s < 0:
                raise BadFitFile(path, where + ".stderr", "negative")
            rd.sigma[name] = s
        else:
            rd.sigma.pop(name, None)
        if v.get("fixed"):
            rd.fixed.add(name)
        else:
            rd.fixed.discard(name)


def _read_correlation(rd: _Read, corr: Any, pre: str, path: str) -> None:
    """A ``correlation`` block ``{names, matrix}`` of one part."""
    if not isinstance(corr, Mapping) or "names" not in corr or "matrix" not in corr:
        raise BadFitFile(path, f"{pre}correlation", "expected {names, matrix}")
    names = [str(n) for n in corr["names"]]
    try:
        R = np.asarray(corr["matrix"], dtype=float)
    except (TypeError, ValueError):
        raise BadFitFile(path, f"{pre}correlation.matrix", "not a numeric matrix") from None
    if R.shape != (len(names), len(names)) or not np.all(np.isfinite(R)):
        raise BadFitFile(path, f"{pre}correlation.matrix",
                         f"expected a finite {len(names)} x {len(names)} matrix, got shape {R.shape}")
    rd.blocks.append((names, R))


def _read_extra(rd: _Read, extra: Mapping[str, Any], pre: str, path: str) -> None:
    """The relay split, its amplitude and the static tables of a part's ``extra``."""
    bl = extra.get("blowing")
    if isinstance(bl, Mapping):
        try:
            r = {c: RelayBlowing(float(bl[c]["D"]), float(bl[c]["m"])) for c in ("M_phi", "M_gamma")}
            if all(math.isfinite(x.D) and math.isfinite(x.m) for x in r.values()):
                rd.relay = r
        except (KeyError, TypeError, ValueError):
            pass
        if rd.amplitude is None and isinstance(bl.get("amplitude"), (int, float)):
            rd.amplitude = float(bl["amplitude"])
    if isinstance(extra.get("tables"), Mapping):
        try:
            rd.tables = StaticTables.from_dict(extra["tables"])
        except (KeyError, TypeError, ValueError) as e:
            raise BadFitFile(path, f"{pre}extra.tables", str(e)) from None


def _read(doc: Any, path: str, amplitude: float | None) -> _Read:
    """Every part of the document, lowest precedence first."""
    rd = _Read(amplitude=amplitude)
    for key, part in _parts(doc, path):
        pre = f"{key}." if key else ""
        _read_parameters(rd, part.get("parameters"), pre, path)
        if part.get("correlation"):
            _read_correlation(rd, part["correlation"], pre, path)
        if isinstance(part.get("extra"), Mapping):
            _read_extra(rd, part["extra"], pre, path)
    if not rd.values:
        raise BadFitFile(path, "parameters", "no model.md parameter found")
    return rd


def _model_params(values: Mapping[str, float], path: str) -> ModelParams:
    """Table 1 with the document's values, checked for a physical model."""
    try:
        params = PAPER_TABLE1.replace(**{n: values[n] for n in ModelParams.names() if n in values})
    except (KeyError, ValueError) as e:
        raise BadFitFile(path, "parameters", str(e)) from None
    for n in ("tau_phi", "tau_gamma", "tau_l", "tau_n", "I_Mx", "I_Mz"):
        if not getattr(params, n) > 0:
            raise BadFitFile(path, f"parameters.{n}", f"must be > 0, got {getattr(params, n):g}")
    if not params.I_Mx - params.C_pdd > 0:
        raise BadFitFile(path, "parameters.C_pdd", "I_Mx - C_pdd must be > 0 (roll apparent inertia)")
    if not params.I_Mz - params.D_gdd > 0:
        raise BadFitFile(path, "parameters.D_gdd", "I_Mz - D_gdd must be > 0 (gamma apparent inertia)")
    return params


def _linear_part(values: Mapping[str, float], params: ModelParams, tab: StaticTables | None, amp: float,
                 path: str, warn: list[str]) -> tuple[dict[str, float], list[str], float | None, float | None]:
    """Table 2 values and the equilibrium: the document's, else from the tables.

    Returns the values found, the names still missing, phi_E and gamma_E (None: unknown).
    """
    phi_E = values.get("phi_E")
    gamma_E = values.get("gamma_E")
    lin_vals = {n: values[n] for n in BLOWING_NAMES if n in values}
    missing = [n for n in BLOWING_NAMES if n not in lin_vals]
    if missing and tab is not None:
        c0 = lin_vals.get("C_mu0", PAPER_TABLE2.C_mu0)
        eq = None if phi_E is None or gamma_E is None else (phi_E, gamma_E)
        try:
            lm = linearise(params, tab, C_mu0=c0, amplitude=amp, equilibrium=eq)
        except ValueError as e:
            raise BadFitFile(path, "tables", f"cannot linearise: {e}") from None
        for n in missing:
            lin_vals[n] = float(getattr(lm.blowing, n))
        if phi_E is None:
            phi_E, gamma_E = float(lm.x_E[2]), float(lm.x_E[3])
        warn.append("from the static tables: " + ", ".join(missing))
        missing = []
    if tab is not None and (phi_E is None or gamma_E is None):
        try:
            phi_E, gamma_E = find_equilibrium(tab)
        except ValueError as e:
            raise BadFitFile(path, "tables", f"no equilibrium: {e}") from None
        warn.append("equilibrium from the static tables")
    return lin_vals, missing, phi_E, gamma_E


def _covariance(rd: _Read) -> tuple[list[str], np.ndarray | None]:
    """The uncertain parameters (a sigma > 0, not fixed) and their covariance.

    Correlation blocks apply where given, independence otherwise; a correlation matrix
    rounded on output may be slightly indefinite, so negative eigenvalues are clipped.
    """
    sigma = rd.sigma
    uncertain = [n for n in list(ModelParams.names()) + list(BLOWING_NAMES)
                 if n in sigma and sigma[n] > 0 and n not in rd.fixed]
    cov = np.diag([sigma[n] ** 2 for n in uncertain]) if uncertain else None
    if cov is not None:
        idx = {n: i for i, n in enumerate(uncertain)}
        for names, R in rd.blocks:
            for a, na in enumerate(names):
                for b, nb in enumerate(names):
                    if a != b and na in idx and nb in idx:
                        cov[idx[na], idx[nb]] = R[a, b] * sigma[na] * sigma[nb]
        w, V = np.linalg.eigh(cov)
        if w.min() < 0:
            cov = (V * np.clip(w, 0, None)) @ V.T
    return uncertain, cov


def plant_from_dict(doc: Any, path: str = "<dict>", tables: StaticTables | None = None,
                    amplitude: float | None = None) -> ControlPlant:
    """Build a :class:`ControlPlant` from a fit document (see the module docstring).

    Parameters
    ----------
    doc : mapping
        The parsed JSON.
    path : str
        Its name, for error messages.
    tables : StaticTables, optional
        Static tables; they also supply whatever of Table 2 the document lacks
        (derivatives and describing-function gains at ``C_mu0`` and ``amplitude``).
    amplitude : float, optional
        Describing-function amplitude [-]; default the document's
        (``extra.blowing.amplitude``) or 0.01.

    Raises
    ------
    BadFitFile
        Malformed or physically impossible content (names the field).
    """
    rd = _read(doc, path, amplitude)
    amp = 0.01 if rd.amplitude is None else rd.amplitude
    if not amp > 0:
        raise BadFitFile(path, "extra.blowing.amplitude", "must be > 0")
    tab = tables if tables is not None else rd.tables
    warn: list[str] = []
    if rd.undetermined:
        warn.append("not determined by the fit (null), treated as missing: " + ", ".join(rd.undetermined))
    defaulted = [n for n in ModelParams.names() if n not in rd.values and n not in ("phi_limit", "gamma_limit")]
    params = _model_params(rd.values, path)
    lin_vals, missing, phi_E, gamma_E = _linear_part(rd.values, params, tab, amp, path, warn)
    defaulted += missing
    blowing = LinearBlowing(**{**PAPER_TABLE2.to_dict(), **lin_vals})
    if not 0 <= blowing.C_mu0 < 0.1:
        raise BadFitFile(path, "parameters.C_mu0", f"expected 0 <= C_mu0 < 0.1, got {blowing.C_mu0:g}")
    if defaulted:
        warn.append("taken from the paper's Tables 1 and 2: " + ", ".join(defaulted))
    uncertain, cov = _covariance(rd)
    return ControlPlant(
        params=params, blowing=blowing,
        phi_E=0.0 if phi_E is None else float(phi_E), gamma_E=0.0 if gamma_E is None else float(gamma_E),
        amplitude=amp, tables=tab, relay=rd.relay, sigma=dict(rd.sigma),
        cov_names=tuple(uncertain), cov=cov, defaulted=tuple(defaulted), source=path,
        warnings=tuple(warn),
    )


def load_plant(path: str | Path, tables: StaticTables | None = None,
               amplitude: float | None = None) -> ControlPlant:
    """Read a fit document from disk (see :func:`plant_from_dict`).

    Raises
    ------
    FileNotFoundError
        No such file.
    BadFitFile
        Not JSON, or malformed content.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise BadFitFile(p.name, "(json)", f"not valid JSON: {e.msg} at line {e.lineno}") from None
    return plant_from_dict(doc, p.name, tables=tables, amplitude=amplitude)

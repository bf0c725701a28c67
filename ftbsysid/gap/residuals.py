"""Where the gap lies: residuals against the noise floor, in time, frequency and state.

Every residual is normalised by its run's noise floor (``GapData``), so under the
hypothesis "the model is right" it is noise of unit variance. A *region* (a time window,
a band, a bin of a state) is a finding when its mean square is clearly above one:

* the ratio ``rms / noise`` exceeds ``min_ratio`` (a practical threshold: noise floors
  estimated from short locked records are good to some 10-20 %), and
* the excess is significant: ``z = (ms - 1) sqrt(n_eff / 2)`` with ``n_eff = n /
  inflation`` (the noise record's own autocorrelation, Bartlett-windowed) gives a
  one-sided normal p-value below ``alpha`` divided by the number of regions tested
  (Bonferroni).

The findings are ranked by excess, ``(ms - 1) * share`` (a region's excess density times
its share of the channel's excess: large regions that hold most of the gap come first).
The *leading* finding, the one the diagnosis reports as where the gap lies, is chosen by
intensity instead: the significant region with the highest ``rms / noise`` among those
that hold at least ``lead_share`` of their channel's excess. Regions of different
variables overlap (the samples "while phi decreases" of a run released at 45 deg of roll
are mostly those at |phi| > 30 deg), and the excess ranking then picks between two
descriptions of the same samples by their size; the most intense region is the one that
names the variable the gap depends on (the tubing moment acts at |phi| > 40 deg, and
there the residual is densest).

Per channel the summary also carries the whiteness test (Ljung-Box over 20 lags, with the
95 % bound of the autocorrelation +-1.96/sqrt(n)) and the cross-correlation of the
residual with the attitude, with the same bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from scipy import stats
from scipy.signal import welch

from ftbsysid.gap.data import FREE_CHANNELS, STEP_CHANNELS, GapData, chi2_noise_sd, inflation

DEG = math.pi / 180.0
_BANDS = ((0.0, 2.0), (2.0, 10.0), (10.0, 50.0), (50.0, math.inf))


@dataclass(frozen=True)
class Finding:
    """One region where the residual exceeds the noise.

    Attributes
    ----------
    channel : str
        ``phi``, ``gamma`` (free runs) or ``M_phi``, ``M_gamma`` (step runs).
    kind : str
        ``"time"``, ``"frequency"`` or ``"state"``.
    region : str
        Human-readable region (``"near the stop"``, ``"|gamma| >= 20 deg"``,
        ``"2-10 Hz"`` ...).
    key : str
        Stable machine key of the region (``time:near_stop``, ``state:gamma_abs:20-inf``).
    ratio : float
        rms of the normalised residual in the region (1 = at the noise) [-].
    n : int
        Samples in the region.
    z, p_value : float
        Significance of the excess (see module doc).
    share : float
        Fraction of the channel's total excess chi-square that lies in the region.
    runs : tuple of str
        Runs contributing, worst first.
    significant : bool
    """

    channel: str
    kind: str
    region: str
    key: str
    ratio: float
    n: int
    z: float
    p_value: float
    share: float
    runs: tuple[str, ...]
    significant: bool

    def to_dict(self) -> dict[str, Any]:
        return {"channel": self.channel, "kind": self.kind, "region": self.region, "key": self.key,
                "ratio": self.ratio, "n": self.n, "z": self.z, "p_value": self.p_value,
                "share": self.share, "runs": list(self.runs), "significant": self.significant}


def free_regions(d: Any) -> dict[tuple[str, str, str], np.ndarray]:
    """Boolean masks of the time and state regions of one free run, keyed by (kind, key,
    label)."""
    t = d.t
    n = t.size
    T = t[-1] if n else 0.0
    eq = d.eq
    phi = eq.get("phi", d.y[:, 0])
    gam = eq.get("gamma", d.y[:, 1])
    phid = eq.get("phi_d", np.gradient(phi, t))
    gamd = eq.get("gamma_d", np.gradient(gam, t))
    w = min(0.25, 0.2 * T)
    out = {
        ("time", "time:after_release", "just after release (first %.2f s)" % w): t < w,
        ("time", "time:middle", "middle of the free motion"): (t >= w) & (t <= T - w),
        ("time", "time:near_stop", "near the stop (last %.2f s)" % w): t > T - w,
        ("state", "state:phi_d:+", "while phi increases"): phid > 0,
        ("state", "state:phi_d:-", "while phi decreases"): phid < 0,
        ("state", "state:gamma_d:+", "while gamma increases"): gamd > 0,
        ("state", "state:gamma_d:-", "while gamma decreases"): gamd < 0,
        ("state", "state:blowing:on", "with blowing on"): np.abs(d.cmu) > 1e-6,
        ("state", "state:blowing:off", "with blowing off"): np.abs(d.cmu) <= 1e-6,
    }
    for lo, hi in ((0, 15), (15, 30), (30, 40), (40, None)):
        m = (np.abs(phi) >= lo * DEG) & ((np.abs(phi) < hi * DEG) if hi else True)
        out[("state", f"state:phi_abs:{lo}-{hi or 'inf'}", f"{lo} <= |phi| < {hi} deg" if hi else f"|phi| >= {lo} deg")] = m
    for lo, hi in ((0, 10), (10, 20), (20, None)):
        m = (np.abs(gam) >= lo * DEG) & ((np.abs(gam) < hi * DEG) if hi else True)
        out[("state", f"state:gamma_abs:{lo}-{hi or 'inf'}", f"{lo} <= |gamma| < {hi} deg" if hi else f"|gamma| >= {lo} deg")] = m
    for lo, hi in ((0, 0.5), (0.5, 2.0), (2.0, None)):
        sp = np.hypot(phid, gamd)
        m = (sp >= lo) & ((sp < hi) if hi else True)
        out[("state", f"state:rate:{lo}-{hi or 'inf'}", f"{lo} <= |rate| < {hi} rad/s" if hi else f"|rate| >= {lo} rad/s")] = m
    return out


def step_regions(s: Any) -> dict[tuple[str, str, str], np.ndarray]:
    """Boolean masks of the time regions of one step run's compared window, keyed by
    (kind, key, label): before, at, after the step and settled."""
    t = s.t[s.win] - s.t_step
    return {
        ("time", "time:before_step", "before the step"): t < 0,
        ("time", "time:at_step", "at the step (first 0.1 s)"): (t >= 0) & (t < 0.1),
        ("time", "time:after_step", "after the step (0.1-0.5 s)"): (t >= 0.1) & (t < 0.5),
        ("time", "time:settled", "settled (after 0.5 s)"): t >= 0.5,
    }


def _sig(ms: float, n_eff: float) -> tuple[float, float]:
    if n_eff <= 0:
        return 0.0, 1.0
    z = (ms - 1.0) * math.sqrt(n_eff / 2.0)
    return float(z), float(stats.norm.sf(z))


def localise(data: GapData, residuals: Mapping[str, np.ndarray], *, min_ratio: float = 1.5,
             alpha: float = 1e-3, min_samples: int = 30,
             lead_share: float = 0.25) -> tuple[list[Finding], dict[str, Any]]:
    """Findings (the leading one first, then significant first, by excess; see the
    module doc) and a per-channel summary.

    Parameters
    ----------
    data : GapData
    residuals : mapping
        run_id -> (N, 2) normalised residuals (:func:`ftbsysid.gap.refit.residuals_by_run`).
    min_ratio : float
        rms/noise above which a region counts as a gap [-].
    alpha : float
        Family-wise significance level (Bonferroni over the regions).
    min_samples : int
        Fewest samples of a time or state region that is tested.
    lead_share : float
        Least share of its channel's excess above noise a time or state region must hold
        to lead [-]; without one, the first by excess leads.
    """
    infl_free, infl_step = _channel_inflation(data)
    acc, totals = _accumulate(data, residuals, infl_free, infl_step)
    found = _findings(acc, totals, min_samples=min_samples, min_ratio=min_ratio, alpha=alpha)
    leaders = [f for f in found if f.significant and f.kind != "frequency" and f.share >= lead_share]
    if leaders:
        lead = max(leaders, key=lambda f: f.ratio)
        found.remove(lead)
        found.insert(0, lead)
    return found, _channel_summary(data, residuals)


def _channel_inflation(data: GapData) -> tuple[list[float], list[float]]:
    """Per channel of the free and of the step runs, the median variance inflation of
    the noise records of 50 samples or more (1 where there are none)."""
    infl_free = [1.0] * len(FREE_CHANNELS)
    if data.free_noise:
        for c in range(len(FREE_CHANNELS)):
            vals = [inflation(nz[:, c]) for nz in data.free_noise if len(nz) >= 50]
            infl_free[c] = float(np.median(vals)) if vals else 1.0
    infl_step = [1.0, 1.0]
    if data.step:
        for c in range(2):
            vals = [inflation(s.noise[:, c]) for s in data.step if len(s.noise) >= 50]
            infl_step[c] = float(np.median(vals)) if vals else 1.0
    return infl_free, infl_step


def _accumulate(data: GapData, residuals: Mapping[str, np.ndarray], infl_free: Sequence[float],
                 infl_step: Sequence[float]) -> tuple[dict[tuple[str, str, str, str], list], dict[str, list[float]]]:
    """Per (channel, kind, key, label): [sum of squares, samples, run_id -> mean square,
    inflation(, effective samples of a band)]; and per channel [sum of squares, samples,
    inflation] over all its runs."""
    acc: dict[tuple[str, str, str, str], list] = {}
    totals: dict[str, list[float]] = {}
    for group, runs, chans, regions_of, infl in (
        ("free", data.free, FREE_CHANNELS, free_regions, infl_free),
        ("step", data.step, STEP_CHANNELS, step_regions, infl_step),
    ):
        for d in runs:
            r = residuals[d.run_id]
            regs = regions_of(d)
            for c, ch in enumerate(chans):
                rc = r[:, c]
                tot = totals.setdefault(ch, [0.0, 0.0, infl[c]])
                tot[0] += float(np.sum(rc ** 2))
                tot[1] += rc.size
                for (kind, key, label), m in regs.items():
                    m = np.asarray(m, bool)
                    if not m.any():
                        continue
                    a = acc.setdefault((ch, kind, key, label), [0.0, 0, {}, infl[c]])
                    ss = float(np.sum(rc[m] ** 2))
                    a[0] += ss
                    a[1] += int(m.sum())
                    a[2][d.run_id] = ss / m.sum()
        # frequency: Welch of the residual against that of the noise record
        for c, ch in enumerate(chans):
            fr = _bands(runs, residuals, data, group, c)
            for (lo, hi), (ratio2, n_eff, per_run, nb) in fr.items():
                label = f"{lo:g}-{hi:g} Hz" if math.isfinite(hi) else f"above {lo:g} Hz"
                acc[(ch, "frequency", f"frequency:{lo:g}-{hi:g}", label)] = [ratio2 * nb, nb, per_run, 1.0, n_eff]
    return acc, totals


def _findings(acc: Mapping[tuple[str, str, str, str], list], totals: Mapping[str, list[float]], *,
              min_samples: int, min_ratio: float, alpha: float) -> list[Finding]:
    """The regions as findings, significant first, then by excess (see the module doc)."""
    n_tests = max(1, len(acc))
    found = []
    for (ch, kind, key, label), a in acc.items():
        ss, n, per_run, infl = a[0], a[1], a[2], a[3]
        if n < min_samples and kind != "frequency":
            continue
        ms = ss / max(n, 1)
        n_eff = a[4] if len(a) > 4 else n / infl
        z, p = _sig(ms, n_eff)
        tot = totals.get(ch, [0.0, 1.0])
        excess_tot = max(tot[0] - tot[1], 1e-12)
        share = float(max(ss - n, 0.0) / excess_tot) if kind != "frequency" else float("nan")
        ratio = math.sqrt(max(ms, 0.0))
        sig = bool(ratio > min_ratio and p < alpha / n_tests)
        worst = tuple(k for k, _ in sorted(per_run.items(), key=lambda kv: -kv[1]))
        found.append(Finding(ch, kind, label, key, ratio, int(n), z, p, share, worst, sig))
    found.sort(key=lambda f: (not f.significant, -(f.ratio ** 2 - 1) * (f.share if f.share == f.share else 0.5)))
    return found


def _channel_summary(data: GapData, residuals: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Per channel: rms ratio, the floor's own standard error of it, whiteness and the
    cross-correlation with the attitude (free runs)."""
    summary: dict[str, Any] = {}
    for group, runs, chans in (("free", data.free, FREE_CHANNELS), ("step", data.step, STEP_CHANNELS)):
        if not runs:
            continue
        for c, ch in enumerate(chans):
            rs = [residuals[d.run_id][:, c] for d in runs]
            allr = np.concatenate(rs)
            # how well the floor itself is known: the rms ratio's standard error from it
            fse = 0.5 * chi2_noise_sd(data.floor_error, [d.run_id for d in runs], [x.size for x in rs], c,
                                      noise=False) / max(allr.size, 1)
            summary[ch] = {"runs": group, "rms_ratio": float(np.sqrt(np.mean(allr ** 2))), "n": int(allr.size),
                           "floor_rms_se": float(fse) if data.floor_error else None,
                           **_whiteness(rs),
                           **(_xcorr(rs, [np.nan_to_num(d.y[:, c]) for d in runs]) if group == "free" else {})}
    return summary


def _bands(runs, residuals, data: GapData, group: str, c: int):
    """Band power of the residual over that of the noise record (both normalised)."""
    out: dict[tuple[float, float], tuple[float, float, list, float]] = {}
    if not runs:
        return out
    Pr, Pn, fs_all = [], [], []
    for i, d in enumerate(runs):
        r = residuals[d.run_id][:, c]
        dt = float(d.t[1] - d.t[0])
        fs = 1.0 / dt
        nz = (data.free_noise[i][:, c] / d.sigma[c]) if group == "free" and data.free_noise else (
            d.noise[:, c] / d.sigma[c] if group == "step" else np.zeros(0))
        if nz.size < 32 or r.size < 32:
            continue
        nper = int(min(256, r.size, nz.size))  # same bins for both
        f, pr = welch(r, fs=fs, nperseg=nper)
        _, pn = welch(nz, fs=fs, nperseg=nper)
        Pr.append((f, pr, r.size, nper, d.run_id))
        Pn.append(pn)
        fs_all.append(fs)
    if not Pr:
        return out
    for lo, hi in _BANDS:
        num = den = 0.0
        n_eff = 0.0
        per_run = {}
        for (f, pr, n, nper, rid), pn in zip(Pr, Pn):
            m = (f >= lo) & (f < hi) & (f > 0)
            # the noise record must resolve the band (3 bins or more), or the ratio is
            # one bin of a short record against a long one
            if m.sum() < 3:
                continue
            num += float(pr[m].sum())
            den += float(pn[m].sum())
            per_run[rid] = float(pr[m].sum() / max(pn[m].sum(), 1e-300))
            # Welch with 50 % overlap: about 2 n / nper segments, 2 dof per bin and segment
            n_eff += m.sum() * max(1.0, 2.0 * n / nper)
        if den > 0 and n_eff > 0:
            out[(lo, hi)] = (num / den, n_eff, per_run, n_eff)
    return out


def _whiteness(rs: Sequence[np.ndarray], lags: int = 20) -> dict[str, Any]:
    acfs = []
    n_tot = 0
    for r in rs:
        r = r - r.mean()
        v = float(r @ r)
        if r.size <= lags + 1 or v <= 0:
            continue
        acfs.append(np.array([float(r[:-k] @ r[k:]) / v for k in range(1, lags + 1)]) * r.size)
        n_tot += r.size
    if not acfs:
        return {}
    acf = np.sum(acfs, axis=0) / n_tot
    q = n_tot * (n_tot + 2) * float(np.sum(acf ** 2 / (n_tot - np.arange(1, lags + 1))))
    bound = 1.96 / math.sqrt(n_tot)
    return {"whiteness": {"ljung_box_q": q, "lags": lags, "p_value": float(stats.chi2.sf(q, lags)),
                          "acf_bound_95": bound, "lags_outside": int(np.sum(np.abs(acf) > bound)),
                          "acf_lag1": float(acf[0])}}


def _xcorr(rs: Sequence[np.ndarray], xs: Sequence[np.ndarray], lags: int = 20) -> dict[str, Any]:
    num = np.zeros(2 * lags + 1)
    n_tot = 0
    for r, x in zip(rs, xs):
        r = r - r.mean()
        x = x - x.mean()
        s = math.sqrt(float(r @ r) * float(x @ x))
        if s <= 0 or r.size <= 2 * lags:
            continue
        for i, k in enumerate(range(-lags, lags + 1)):
            num[i] += (float(r[max(0, k):r.size + min(0, k)] @ x[max(0, -k):x.size - max(0, k)]) / s) * r.size
        n_tot += r.size
    if not n_tot:
        return {}
    ccf = num / n_tot
    bound = 1.96 / math.sqrt(n_tot)
    return {"xcorr_attitude": {"max_abs": float(np.max(np.abs(ccf))), "bound_95": bound,
                               "lags_outside": int(np.sum(np.abs(ccf) > bound))}}

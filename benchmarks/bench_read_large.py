"""Reading a one-hour run at the nominal rates: peak memory and wall time.

Writes a one-hour ``static`` run (acquisition 1 kHz, suspension 2 kHz, blowing 500 Hz,
clocks offset and drifting, a pseudo-random sync line, 360 holds of 10 s) into a
temporary folder, in slices so that writing it needs little memory either, then measures
in a fresh process each:

* ``chunks``: :func:`ftbsysid.ingest.iter_chunks` over the whole run (60 s slices),
  the bounded-memory path; its peak must not grow with the run's length;
* ``load``: :func:`ftbsysid.ingest.load`, which must hold the result (23 float64 columns)
  but nothing proportional beyond it;
* ``h5py``: the baseline, reading every dataset of the file into memory at once.

Peak memory is the tracemalloc peak (numpy and h5py buffers) and the rise of the
process's maximum resident set size over its size before the read. Run by hand::

    python benchmarks/bench_read_large.py [--minutes 60] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

RATES = {"daq": 1000.0, "suspension": 2000.0, "blowing": 500.0}
CLOCKS = {"daq": (0.0, 0.0), "suspension": (1.7371, 43.0), "blowing": (-2.2154, -61.0)}  # offset s, ppm
LSB = 20.0 / 65536
SLICE_S = 60.0


def _q(v: np.ndarray) -> np.ndarray:
    return (np.clip(np.round(v / LSB) * LSB, -10.0, 10.0 - LSB)).astype(np.float32)


def write_long_run(path: Path, minutes: float, seed: int = 0) -> Path:
    """An ftb-daq v1 static run of ``minutes``, written slice by slice."""
    rng = np.random.default_rng(seed)
    T = minutes * 60.0
    hold_s = 10.0
    n_holds = int(T // hold_s)
    phi_set = np.resize(np.array([-20, -10, 0, 10, 20, 10, 0, -10], float), n_holds)
    # sync transitions on the acquisition clock, a pseudo-random 10..100 ms apart
    trans = np.cumsum(rng.uniform(0.010, 0.100, int(T / 0.010) + 100)) - 0.5
    trans = trans[trans < T + 5]
    with h5py.File(path, "w") as f:
        f.attrs.update({"format": "ftb-daq", "format_version": 1, "run_id": "long_static",
                        "kind": "static", "started_utc": "2026-12-13T08:00:00Z", "alpha_deg": 45.0,
                        "operator_notes": "one-hour benchmark run"})
        c = f.create_group("conditions")
        c.attrs.update({"U_mps": 19.5, "rho_kgm3": 1.2, "q_Pa": 228.0, "T_K": 293.0, "p_Pa": 101325.0})
        r = f.create_group("rig")
        r.attrs.update({"S_ref_m2": 0.064, "b_m": 0.3, "d_m": 0.04, "I_Mx_kgm2": 2.6e-4,
                        "I_My_kgm2": 3.19e-3, "I_Mz_kgm2": 3.22e-3, "I_Mxz_kgm2": 0.0,
                        "I_A_kgm2": 0.159, "k_G_Nm": 3.305, "k_T_Nm": 0.0, "C_F_Nms": 1.1e-3,
                        "D_F_Nms": 8.5e-3, "model_mass_kg": 0.9,
                        "cg_from_balance_m": np.array([0.05, 0.0, 0.01]),
                        "balance_from_pivot_m": np.array([-0.02, 0.0, 0.0]),
                        "phi_limit_deg": 105.0, "gamma_limit_deg": 30.0})
        specs = {"daq": {"balance": 6, "pot_phi": None},
                 "suspension": {"pot_gamma": None, "accel": 2, "motor_torque_Nm": None},
                 "blowing": {"cmu_right": None, "cmu_left": None, "command": None}}
        for name, rate in RATES.items():
            off, ppm = CLOCKS[name]
            k = 1.0 + ppm * 1e-6
            n = int(T * rate)
            g = f.create_group(name)
            g.attrs["rate_hz"] = rate
            ch = min(n, 1 << 16)
            g.create_dataset("t", (n,), np.float64, chunks=(ch,))
            g.create_dataset("sync", (n,), np.uint8, chunks=(ch,))
            for ds, nc in specs[name].items():
                g.create_dataset(ds, (n,) if nc is None else (n, nc), np.float32,
                                 chunks=(ch,) if nc is None else (ch, nc))
            step = int(SLICE_S * rate)
            for a in range(0, n, step):
                b = min(n, a + step)
                t_own = (np.arange(a, b) / rate - off) / k  # own clock
                t_acq = off + k * t_own
                g["t"][a:b] = t_own
                g["sync"][a:b] = (np.searchsorted(trans, t_acq) % 2).astype(np.uint8)
                hold = np.clip((t_acq // hold_s).astype(int), 0, n_holds - 1)
                phi = phi_set[hold]
                m = b - a
                if name == "daq":
                    g["pot_phi"][a:b] = _q(phi / 30.0 + 0.01 + rng.normal(0, 2e-3, m))
                    g["balance"][a:b] = _q(0.1 * np.sin(np.radians(phi))[:, None]
                                           + rng.normal(0, 3e-3, (m, 6)))
                elif name == "suspension":
                    g["pot_gamma"][a:b] = _q(0.02 + rng.normal(0, 2e-3, m))
                    g["accel"][a:b] = _q(rng.normal(0, 3e-3, (m, 2)))
                    g["motor_torque_Nm"][a:b] = rng.normal(0, 1e-3, m).astype(np.float32)
                else:
                    g["cmu_right"][a:b] = np.abs(rng.normal(0, 1e-4, m)).astype(np.float32)
                    g["cmu_left"][a:b] = np.abs(rng.normal(0, 1e-4, m)).astype(np.float32)
                    g["command"][a:b] = np.zeros(m, np.float32)
        f["daq/balance"].attrs["channels"] = np.array([b"Fx", b"Fy", b"Fz", b"Mx", b"My", b"Mz"], dtype=object)
        f["daq/balance"].attrs["calibration"] = np.diag([40.0, 40.0, 80.0, 4.0, 4.0, 4.0])
        f["daq/balance"].attrs["zero_volts"] = np.zeros(6)
        f["daq/pot_phi"].attrs.update({"deg_per_volt": 30.0, "zero_volts": 0.01})
        f["suspension/pot_gamma"].attrs.update({"deg_per_volt": 15.0, "zero_volts": 0.02})
        f["suspension/accel"].attrs.update({"mps2_per_volt": np.array([20.0, 20.0]),
                                            "zero_volts": np.zeros(2), "radius_m": np.array([0.3, -0.3])})
        sp = f.create_group("setpoints")
        t0 = np.arange(n_holds) * hold_s + 0.5
        sp["t_start"], sp["t_end"] = t0, t0 + hold_s - 1.0
        sp["phi_deg"], sp["gamma_deg"] = phi_set, np.zeros(n_holds)
        sp["cmu_right"], sp["cmu_left"] = np.zeros(n_holds), np.zeros(n_holds)
    return path


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def measure(mode: str, path: str) -> dict:
    """One measurement, in this (fresh) process."""
    import tracemalloc
    import warnings

    import ftbsysid.ingest as ing

    warnings.simplefilter("ignore")
    # warm the imports and numba/scipy caches on a tiny slice of work first
    base_rss = _rss_mb()
    tracemalloc.start()
    t0 = time.perf_counter()
    rows = 0
    if mode == "chunks":
        for df in ing.iter_chunks(path, seconds=SLICE_S):
            rows += len(df)
    elif mode == "load":
        rows = len(ing.load(path).data)
    else:
        with h5py.File(path, "r") as f:
            arrs = []
            f.visititems(lambda n, o: arrs.append(o[()]) if isinstance(o, h5py.Dataset) else None)
            rows = len(arrs)
    wall = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"mode": mode, "rows": rows, "wall_s": wall, "tracemalloc_peak_mb": peak / 2**20,
            "rss_rise_mb": _rss_mb() - base_rss}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--keep", type=Path, default=None, help="write the run here and keep it")
    ap.add_argument("--modes", default="chunks,load,h5py")
    ap.add_argument("--measure", nargs=2, metavar=("MODE", "FILE"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.measure:
        print(json.dumps(measure(*a.measure)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = a.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "long_static.h5"
        t0 = time.perf_counter()
        if not path.exists():
            write_long_run(path, a.minutes)
        size = path.stat().st_size / 2**20
        print(f"{a.minutes:g}-minute run: {size:.0f} MB on disk (written in {time.perf_counter() - t0:.0f} s)")
        res = {}
        for mode in a.modes.split(","):
            out = subprocess.run([sys.executable, __file__, "--measure", mode, str(path)],
                                 capture_output=True, text=True, check=True)
            res[mode] = r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"  {mode:<7} {r['wall_s']:6.1f} s  peak {r['tracemalloc_peak_mb']:7.0f} MB traced, "
                  f"max RSS +{r['rss_rise_mb']:6.0f} MB  ({r['tracemalloc_peak_mb'] / size:.2f} x file)")
        if "h5py" in res:
            base = res["h5py"]["tracemalloc_peak_mb"]
            for mode in res:
                print(f"  {mode:<7} peak / whole-file read: {res[mode]['tracemalloc_peak_mb'] / base:.2f}")


if __name__ == "__main__":
    main()

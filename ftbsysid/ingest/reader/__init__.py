"""Open an ``ftb-daq`` v1 file and validate it against the contract (daq-format.md).

:func:`open_run` validates a file and gives its :class:`RunHeader` (everything but the
time series); :func:`read_raw` returns a :class:`RawRun`: every field of the file that the toolkit
uses, checked, in *file* units (volts, degrees, each computer's own clock). Conversion to
engineering units and to one time base is done by :mod:`ftbsysid.ingest.units` and
:mod:`ftbsysid.ingest.clocks`.

What is checked (anything else in the file is ignored):

* root attributes ``format == "ftb-daq"``, ``format_version == 1`` (any int-like number),
  ``run_id``, ``kind`` (one of :data:`KINDS`), ``started_utc``, ``alpha_deg``;
  ``operator_notes`` optional. String attributes may be ``str``, ``bytes`` or numpy
  arrays of either; bytes are decoded as UTF-8.
* ``/conditions``: ``U_mps``, ``rho_kgm3``, ``q_Pa``, ``T_K``, ``p_Pa`` (all five are
  required: the contract lists them and every sample has them), finite, physically
  possible.
* ``/rig``: every constant of the table, finite, scalars or (3,) vectors; inertias,
  masses, lengths and stop limits must be positive, and no constant beyond a generous
  bound for its unit (:data:`RIG_MAGNITUDE`: a unit or typing error).
* ``/daq``, ``/suspension``, ``/blowing``: ``rate_hz > 0``, datasets present with the
  right shapes, real numeric dtypes, equal lengths within a group, ``t`` finite and
  strictly increasing, channels finite, ``sync`` integer or bool with values in {0, 1},
  and the calibration attributes (finite, and bounded likewise).

The time series are validated in one pass of slices of :data:`SCAN_CHUNK` samples
(:func:`~ftbsysid.ingest.reader.scan.scan_stream`), which keeps only what is small whatever the run's length: the sync
transitions, the median interval, the gaps, the extremes of the ADC channels.

Gaps
    An interval longer than ``GAP_FACTOR`` (1.5) median intervals is a gap (dropped
    samples); it is reported and what depends on the missing samples is masked.
Clipping
    An ADC channel (the balance bridges, the potentiometers, the accelerometers) is
    clipped at its maximum (minimum) when at least ``CLIP_MIN_SAMPLES`` (5) samples sit
    exactly at it and at least ``CLIP_PILEUP`` (3) times as many as at the next lower
    (higher) value: an unclipped noisy signal thins out towards its extremes, a
    saturated one piles up at the limit code. Not applied to a channel that stays on
    one value for more than half of its samples away from the extremes (noise below one
    code: the pile-up says nothing there), and a constant channel is never clipped.
* ``/setpoints``: required for ``static``, ``step`` and ``wind_off``; six 1-D datasets
  of equal length, finite, ``t_end > t_start``.
* ``/events``: ``t`` and ``label`` of equal length; labels ``str`` or ``bytes``;
  unknown labels are dropped with an :class:`IngestWarning`. The contract makes
  ``/events`` optional only for ``static`` and ``wind_off``; we nevertheless accept its
  absence for the other kinds (with a warning) because events can be detected from the
  data (:mod:`ftbsysid.ingest.segment`).
"""

from __future__ import annotations

from .checker import Checker, decode_str, decode_str_list
from .contract import (ADC_CHANNELS, BALANCE_CHANNELS, CLIP_MIN_SAMPLES, CLIP_PILEUP,
                       CONDITION_MAGNITUDE, CONDITIONS, EVENT_LABELS, EVENTS_OPTIONAL_FOR, FORMAT,
                       FORMAT_VERSION, GAP_FACTOR, KINDS, RIG_CONSTANTS, RIG_MAGNITUDE,
                       SCAN_CHUNK, SETPOINT_FIELDS, SETPOINTS_REQUIRED_FOR, STREAM_SPECS,
                       VOLTS_MAGNITUDE)
from .runfile import RawRun, RawStream, RunHeader, open_run, read_raw
from .scan import Extremes, StreamInfo, read_slice, scan_stream, stream_header

__all__ = [
    "ADC_CHANNELS", "BALANCE_CHANNELS", "CLIP_MIN_SAMPLES", "CLIP_PILEUP", "CONDITION_MAGNITUDE",
    "CONDITIONS", "EVENT_LABELS", "EVENTS_OPTIONAL_FOR", "FORMAT", "FORMAT_VERSION",
    "GAP_FACTOR", "KINDS", "RIG_CONSTANTS", "RIG_MAGNITUDE", "SCAN_CHUNK", "SETPOINT_FIELDS",
    "SETPOINTS_REQUIRED_FOR", "STREAM_SPECS", "VOLTS_MAGNITUDE", "Checker", "Extremes",
    "RawRun", "RawStream", "RunHeader", "StreamInfo", "decode_str", "decode_str_list",
    "open_run", "read_raw", "read_slice", "scan_stream", "stream_header",
]

"""Running analysis for the dashboard: spectrum, alpha, V-bar and V_c so far.

The dashboard redoes the paper's analysis (Ichiki 1995, sec. 3) on the
samples taken since St' last changed, as they come in:

- the slab-averaged power spectrum of the largest power of two of samples
  available (at most the paper's 16384; :func:`granviz.analysis.spectra.slab_spectrum`);
- V-bar, the mean downward speed over the same samples;
- V_c, the speed of the density pattern, from the kymograph of the newest
  :data:`VC_ROWS` samples (:func:`granviz.analysis.density.cluster_speed`), which
  bounds the cost and lets V_c follow a change of St';
- f_c = V_c / Lz, f_s = V-bar / 4 a and alpha fitted between them with the
  segment error of :func:`granviz.analysis.spectra.alpha_with_error`, once the range
  holds enough frequencies; until then a note says what is missing.

Everything is delegated to :func:`granviz.analysis.spectra.analyze_series`; this
module only picks the samples and turns failures into notes.
"""

from __future__ import annotations

import math

import numpy as np

from .threads import lower_this_thread

__all__ = ["live_analysis", "MIN_SAMPLES", "VC_ROWS"]

#: Fewest samples for a spectrum (77 a/U0 at 0.3 a/U0 per sample).
MIN_SAMPLES = 256
#: Kymograph rows used for V_c (614 a/U0 at 0.3 a/U0 per sample).
VC_ROWS = 2048
#: Most samples per spectrum: the paper's record length.
MAX_SAMPLES = 16384
#: A live analysis that took t seconds waits IDLE_FACTOR * t before the next.
IDLE_FACTOR = 4.0


def _largest_power_of_two(n):
    return 1 << (int(n).bit_length() - 1)


def live_analysis(slab, kymo, v_bar, lz, dt_sample, slab_height=4.0, t0=None):
    """Table II quantities of the samples given (the newest ones are used).

    Parameters
    ----------
    slab : array_like, shape (T, n_slabs)
        Slab density series (counts).
    kymo : array_like, shape (T, n_bins)
        Kymograph rows of the same samples.
    v_bar : array_like, shape (T,)
        Mean downward particle speed of each sample, U0.
    lz : float
        Cell height, a.
    dt_sample : float
        Sampling interval, a/U0.
    slab_height : float
        Slab height for f_s = V-bar / slab_height, a (paper: 4).
    t0 : float, optional
        Time of the first sample given, a/U0 (only for the note).

    Returns
    -------
    dict
        ``n_used`` (samples in the spectrum, 0 if none), ``f_over_f0``, ``S``
        (None without a spectrum), ``fit`` (:class:`granviz.analysis.spectra.AlphaFit`
        or None), ``alpha``, ``alpha_err``, ``V_c``, ``V_bar``,
        ``f_c_over_f0``, ``f_s_over_f0`` (NaN when unknown) and ``note``.
    """
    from granviz.analysis.spectra import analyze_series

    nan = float("nan")
    out = {"n_used": 0, "f_over_f0": None, "S": None, "fit": None, "alpha": nan,
           "alpha_err": nan, "V_c": nan, "V_bar": nan, "f_c_over_f0": nan,
           "f_s_over_f0": nan, "note": ""}
    slab = np.asarray(slab, dtype=float)
    n = len(slab)
    if n:
        out["V_bar"] = float(np.mean(v_bar[-min(n, MAX_SAMPLES):]))
    if n < MIN_SAMPLES:
        out["note"] = (f"spectrum after {MIN_SAMPLES} samples "
                       f"({MIN_SAMPLES * dt_sample:g} a/U0 at this St'); {n} so far")
        return out
    n_used = min(_largest_power_of_two(n), MAX_SAMPLES)
    k = np.asarray(kymo, dtype=float)[-min(n, VC_ROWS):]
    try:
        res = analyze_series(slab[-n_used:], k, -np.asarray(v_bar, float)[-n_used:, None],
                             lz, dt_sample, slab_height=slab_height, n_last=n_used,
                             kymo_input="kymograph")
    except ValueError as exc:
        out["note"] = f"no spectrum: {exc}"
        return out
    out.update(n_used=n_used, f_over_f0=res["f_over_f0"], S=res["S"], fit=res["fit"],
               alpha=res["alpha"], alpha_err=res["alpha_err"], V_c=res["V_c"],
               V_bar=res["V_bar"], f_c_over_f0=res["f_c_over_f0"],
               f_s_over_f0=res["f_s_over_f0"], note=res["note"])
    if math.isnan(out["alpha"]) and not out["note"]:
        out["note"] = "alpha not fitted yet"
    return out


class AnalysisWorker:
    """Thread that runs :func:`live_analysis` for one session, off the UI thread.

    The analysis of 16384 samples takes tens of milliseconds of numpy work
    with many short GIL releases; on the session's (Bokeh) thread, with the
    simulation thread competing for the GIL, that stalls the page for up to
    half a second. Here it runs beside both, and the periodic callback only
    picks up the newest result.

    Live mode: every ``every`` seconds, if the buffer holds new samples, the
    samples since the last change of St' (at most 16384) are analysed; an
    analysis that took t seconds waits at least ``IDLE_FACTOR * t`` before
    the next, so that it never takes more than a fifth of the time (the
    320 slabs of a 1280-a pipe took 0.5 s per analysis, measured).
    Replay mode (:meth:`submit`): the arrays given are analysed once.

    Parameters
    ----------
    buffer : app.buffer.SnapshotBuffer
    every : float
        Seconds between live analyses (default 1.5).
    """

    def __init__(self, buffer, every=1.5, name="granviz-analysis"):
        import threading

        self.buffer = buffer
        self.every = float(every)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._job = None
        self._job_id = 0
        self._live = True
        self._result = None        # (key, result)
        self.error = None
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)

    @property
    def thread(self):
        return self._thread

    def start(self):
        self._thread.start()
        return self

    def follow_live(self):
        with self._lock:
            self._live = True
            self._job = None
        self._wake.set()

    def submit(self, slab, kymo, v_bar, lz, dt_sample, slab_height):
        """Replay mode: analyse these arrays (newest request wins); returns its key."""
        with self._lock:
            self._live = False
            self._job_id += 1
            self._job = (("replay", self._job_id), (slab, kymo, v_bar, lz, dt_sample,
                                                     slab_height))
            key = self._job[0]
        self._wake.set()
        return key

    def latest(self):
        """``(key, result)`` of the newest analysis, or None."""
        with self._lock:
            return self._result

    def stop(self, timeout=10.0):
        import threading

        self._stop.set()
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _main(self):
        import time as _time
        lower_this_thread()  # the simulation thread first (app.threads)
        # loaded before the first analysis, so that its time is not the import's
        import granviz.analysis.spectra  # noqa: F401

        last_key = None
        next_live = 0.0
        while not self._stop.is_set():
            with self._lock:
                job, live = self._job, self._live
                self._job = None
            try:
                if job is not None:
                    key, args = job
                    res = live_analysis(*args)
                    with self._lock:
                        self._result = (key, res)
                elif live and _time.monotonic() >= next_live:
                    snap = self.buffer.latest()
                    if snap is not None and snap.params is not None:
                        key = ("live", snap.generation, snap.segment_start, snap.n_samples)
                        if key != last_key:
                            last_key = key
                            t0 = _time.monotonic()
                            next_live = t0 + self.every
                            self._analyse_live(snap, key)
                            t1 = _time.monotonic()
                            next_live = max(next_live, t1 + IDLE_FACTOR * (t1 - t0))
                self.error = None
            except Exception as exc:  # keep the session alive; the UI shows it
                self.error = f"analysis failed: {exc!r}"
            self._wake.wait(0.1)
            self._wake.clear()

    def _analyse_live(self, snap, key):
        s = self.buffer.samples(since=snap.segment_start, last=MAX_SAMPLES,
                                columns=("slab", "kymo", "v_bar"))
        if s["generation"] != snap.generation:
            return
        lz = float(snap.box[2])
        n_slabs = s["slab"].shape[1] if s["slab"].ndim == 2 else 20
        res = live_analysis(s["slab"], s["kymo"], s["v_bar"], lz, snap.dt_sample,
                            slab_height=lz / n_slabs)
        with self._lock:
            if self._live:
                self._result = (key, res)

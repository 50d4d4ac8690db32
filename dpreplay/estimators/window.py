"""The estimator stack a piece of a log at a time, in memory bounded by how far
back the signal checks look, not by the log: what ``stack.run_stack`` gives per
sample (estimates, innovations, DVL states, check codes), bit for bit, for a log
fed in pieces of any size.

What is carried from one piece to the next: the rows the checks still need
(``checks.reach``: about 100 s before the first sample whose verdict is not
final, further back only for a signal frozen without companions) with their
verdicts, where each angle's unwrapping stands (``checks.unwrap_on``), the DVL
logic's memory, the last finite value of each held input (``stack.HELD``) and
the filters' carried state (``stack._stretch``). The set-up the whole log
decides (``stack.LogFacts``) is judged on its first DVL readings, so rows wait
until those are in (a log with fewer readings than that is held whole; ``live``
waits ``ping_wait_s`` at most), except what only the whole log can say: whether
the filters get a force input and whether the log has a heading, which the
caller gives."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dpreplay.estimators.checks import (ANGLES, UNWRAP_START, check_signals, check_window, reach, settle_s,
                                       unwrap_on)
from dpreplay.estimators.lock import lock_memory
from dpreplay.estimators.params import EstimatorConfig
from dpreplay.estimators.stack import (CHECKED, HELD, _start, _stretch, estimate_table, filter_rows,
                                       innovation_table, lock_table, log_facts)
from dpreplay.model.params import VehicleModel

#: the filter inputs of a row that the next row's step reads (its force acts until then)
_ROW = ("t", "psi", "z", "zok", "u")


class WindowStepper:
    """``run_stack``'s per-sample tables of a log fed a piece at a time (``feed``).
    ``has_tau``: whether the (horizontal, vertical) filter gets a force input
    (``stack.force_seen`` of the whole log); ``heading``: whether the log has a
    heading at all; ``instrument``, ``resolution``: as for ``run_stack``."""

    def __init__(self, cfg: EstimatorConfig, model: VehicleModel, resolution: dict | None = None,
                 instrument: dict | None = None, has_tau: tuple[bool, bool] = (False, False), heading: bool = True,
                 ping_wait_s: float | None = None):
        """``ping_wait_s``: step after this long of log even if the first DVL readings
        are not all in (``live``: a stream cannot wait for ever), with the set-up
        they give so far; it is judged again at each pass until they are, and the
        first change is kept in ``changed``. ``instrument`` may be set again between
        pieces (a later PD0 piece's facts), with the same check."""
        self.cfg, self.model, self.resolution, self.instrument = cfg, model, resolution, instrument
        self.has_tau, self.heading, self.ping_wait_s = tuple(has_tau), bool(heading), ping_wait_s
        self.changed: str | None = None  # what of the set-up changed after rows were stepped with it
        self._first = None  # the rows the set-up was judged on, once they are all in (t, raw, checked)
        self._facts_of = None  # the instrument the set-up was judged with
        self.buf: dict | None = None  # column -> the rows kept (floats), from row b0 of the log on
        self.b0 = 0
        self.k = 0  # rows stepped
        self.final = 0  # rows whose check verdicts are final
        self.t_before = -np.inf  # the latest stamp before b0 (the checks' windows keep to the latest)
        self.unwrapped: dict = {}  # angle -> its buffered rows unwrapped
        self.unwrap_at = {c: UNWRAP_START for c in ANGLES}
        self.clean: dict = {}  # signal -> the buffered rows' checked values
        self.codes: dict | None = None  # signal -> the buffered rows' check codes
        self.levels: dict = {}  # signal -> the buffered rows' wild-point levels (causal checks)
        self.facts = None
        self.lock_mem = lock_memory()
        self.held_at: dict = {}
        self.carry: dict = {}
        self.prev: dict = {}  # filter -> the last stepped row's inputs (``_ROW``)
        self.held_rows = 0  # the most rows held at once (what the memory is)

    def feed(self, piece, final: bool = False, upto_t: float | None = None):
        """The rows ``piece`` (the log's next rows, a table or column -> values; every
        piece has the same columns) settles: (estimates, innovations, dvl_lock,
        checks) tables as ``run_stack`` gives them, and the instants the DVL logic became unsuitable between
        samples, or None while nothing settles. ``final``: the log ends with it;
        ``upto_t``: step no row stamped later (``live``: rows wait for a PLC trace)."""
        piece = columns_of(piece)
        names = [c for c in CHECKED if c in piece]
        for c in names:
            if c in ANGLES:
                u, self.unwrap_at[c] = unwrap_on(piece[c], self.unwrap_at[c])
                self.unwrapped[c] = np.concatenate([self.unwrapped.get(c, np.zeros(0)), u])
        self.buf = appended(self.buf, piece, len(piece["t"]))
        buf, n = self.buf, len(self.buf["t"])
        self.held_rows = max(self.held_rows, n)
        if n == 0:
            return None
        tt = np.maximum.accumulate(np.concatenate([[self.t_before], buf["t"]]))[1:]
        clean, codes = self._checks(buf, names, tt)
        self.clean, self.codes = clean, codes
        causal = self.cfg.checks.causal  # every verdict final as it is made
        kf = n if final or causal else int(np.searchsorted(tt, tt[-1] - settle_s(self.cfg.checks)))
        self.final = self.b0 + kf
        t = buf["t"]
        col = lambda c, a, b: buf[c][a:b] if c in buf else np.full(b - a, np.nan)  # noqa: E731
        cc = lambda c, a, b: clean[c][a:b] if c in clean else np.full(b - a, np.nan)  # noqa: E731
        if kf == 0:
            return None  # no verdict is final yet
        if self._first is None:  # the set-up, from the first row on, until its readings are all in
            facts = log_facts(t[:kf], lambda c: col(c, 0, kf), lambda c: cc(c, 0, kf), self.cfg, self.instrument,
                              self.has_tau, self.heading)
            waited = self.ping_wait_s is not None and len(t) and tt[-1] - tt[0] >= self.ping_wait_s
            if not (facts.ping_final or final or waited or self.facts is not None):
                return None  # the set-up waits for the first DVL readings
            self._set_facts(facts)
            if facts.ping_final:
                self._first = (t[:kf].copy(), {c: col(c, 0, kf).copy() for c in buf if c != "t"},
                               {c: cc(c, 0, kf) for c in clean})
        elif self.instrument != self._facts_of:  # facts a later piece gave: the set-up judged again
            t1, raw, chk = self._first
            nan = np.full(len(t1), np.nan)
            self._set_facts(log_facts(t1, lambda c: raw.get(c, nan), lambda c: chk.get(c, nan), self.cfg,
                                      self.instrument, self.has_tau, self.heading))
        a, b = self.k - self.b0, kf
        if upto_t is not None and not final:
            b = min(b, int(np.searchsorted(tt, upto_t, side="right")))
        out = None
        if b > a:
            out = self._step(t[a:b], lambda c: col(c, a, b), lambda c: cc(c, a, b),
                             {c: x[a:b] for c, x in codes.items()})
            self.k = self.b0 + b
        self._trim(buf, names, tt, kf)
        return out

    def follow(self, k: int, values: dict) -> None:
        """New values of inputs the checks do not judge (``values``: column -> the
        values of rows ``k`` on, as far as they were fed) for rows not stepped yet."""
        a = k - self.b0
        for c, v in values.items():
            if c in self.buf and c not in CHECKED:
                x = self.buf[c].copy()
                x[a:a + len(v)] = v
                self.buf[c] = x

    def _set_facts(self, facts) -> None:
        """The set-up (``stack.LogFacts``); a change after rows were stepped is kept in ``changed``."""
        if self.facts is not None and self.k > 0 and self.changed is None and repr(facts) != repr(self.facts):
            self.changed = "options"
        self.facts, self._facts_of = facts, self.instrument

    def _checks(self, buf: dict, names: list, tt: np.ndarray):
        """The buffered rows' checked values and codes: the verdicts final at the last
        pass kept, the rest judged over a window reaching back as far as the checks
        look (``checks.reach``)."""
        k = self.final - self.b0
        if self.codes is not None and k >= len(tt):  # no row new since: every verdict is final
            return self.clean, self.codes
        unwrapped = {c: self.unwrapped[c] for c in names if c in ANGLES}
        w0 = reach(tt, buf, names, k, self.cfg.checks) if self.codes is not None and k > 0 else 0
        if self.cfg.checks.causal:  # the new rows alone judged, from the levels carried
            levels = {c: x[w0:] for c, x in self.levels.items()}
            part, pcodes, lv = check_window(tt[w0:], {c: buf[c][w0:] for c in names}, names, self.cfg.checks,
                                            max(k - w0, 0), levels, {c: u[w0:] for c, u in unwrapped.items()})
            self.levels = {c: np.concatenate([self.levels.get(c, np.full(w0, np.nan))[:w0], lv[c]]) for c in names}
        else:
            part, pcodes, _ = check_signals(pd.DataFrame({**{c: x[w0:] for c, x in buf.items()}, "t": tt[w0:]}),
                                            names, self.cfg.checks, {c: u[w0:] for c, u in unwrapped.items()})
            part = {c: part[c].to_numpy(float) for c in names}
            pcodes = {c: pcodes[c].to_numpy() for c in names}
        if w0 == 0 and k <= 0:
            return part, pcodes
        keep = k - w0
        nan, none = np.full(k, np.nan), np.zeros(k, np.int8)  # a signal that came with a later piece: none before
        clean = {c: np.concatenate([self.clean.get(c, nan)[:k], part[c][keep:]]) for c in names}
        codes = {c: np.concatenate([self.codes[c][:k] if c in self.codes else none, pcodes[c][keep:]]) for c in names}
        return clean, codes

    def _step(self, t, col, cc, codes: dict):
        """Rows of the log whose verdicts are final, through the DVL logic and both filters."""
        state, t_uns, h, v = filter_rows(t, col, cc, self.cfg, self.model, self.resolution, self.facts,
                                         self.lock_mem, self.held_at)
        for c in HELD:
            x = (col if c.startswith("tau") else cc)(c)
            ok = np.flatnonzero(np.isfinite(x))
            if len(ok):
                self.held_at[c] = float(x[ok[-1]])
        outs = []
        for args in (h, v):
            c = self.carry.get(args.decl) or self.carry.setdefault(args.decl, _start(args))
            prev = self.prev.get(args.decl)
            last = {f: getattr(args, f)[-1:].copy() for f in _ROW if getattr(args, f) is not None}
            if prev is not None:  # the row before: its force acts on the first of these
                args = args._replace(**{f: np.concatenate([prev[f], getattr(args, f)]) for f in prev})
            outs.append(_stretch(args, c, 1 if prev is not None else 0, len(args.t), False))
            self.prev[args.decl] = last
        oh, ov = outs
        checks = pd.DataFrame({"t": t, **{f"check_{c}": x.astype(np.int64) for c, x in codes.items()}})
        return estimate_table(t, oh, ov), innovation_table(t, oh, ov), lock_table(t, state), checks, t_uns

    def _trim(self, buf: dict, names: list, tt: np.ndarray, kf: int) -> None:
        """Drop the rows neither the checks nor the filters need again (none before
        the set-up is final: it is judged from the first row on)."""
        if self._first is None or kf <= 0:
            return
        cut = min(reach(tt, buf, names, min(kf, len(tt) - 1), self.cfg.checks), self.k - self.b0)
        if cut <= 0:
            return
        self.t_before = float(tt[cut - 1])
        self.buf = {c: x[cut:] for c, x in buf.items()}
        self.unwrapped = {c: u[cut:] for c, u in self.unwrapped.items()}
        self.clean = {c: x[cut:] for c, x in self.clean.items()}
        self.levels = {c: x[cut:] for c, x in self.levels.items()}
        self.codes = {c: x[cut:] for c, x in self.codes.items()}
        self.b0 += cut


def columns_of(rows) -> dict:
    """A log's rows (a table, or column -> values) as column -> float arrays (no
    copy of a float array)."""
    if isinstance(rows, dict):
        return {c: np.asarray(x, float) for c, x in rows.items()}
    return {c: rows[c].to_numpy(float) for c in rows.columns}


def merged(pieces: list) -> list:
    """``pieces`` (arrays, the last one new) with the last two joined while the one
    before is no longer than the last (a binary counter's carries): a pass of one
    row keeps a list of O(log n) pieces, each row copied O(log n) times in all."""
    while len(pieces) > 1 and len(pieces[-2]) <= len(pieces[-1]):
        pieces = pieces[:-2] + [np.concatenate(pieces[-2:])]
    return pieces


def appended(buf: dict | None, piece: dict, n: int) -> dict:
    """The columns of ``buf`` with ``piece``'s ``n`` rows after them (a column one of
    them lacks: NaN there, as ``pd.concat`` fills it)."""
    if buf is None:
        return dict(piece)
    m = len(buf["t"])
    nan = lambda k: np.full(k, np.nan)  # noqa: E731
    return {c: np.concatenate([buf[c] if c in buf else nan(m), piece[c] if c in piece else nan(n)])
            for c in list(buf) + [c for c in piece if c not in buf]}


PING_WAIT_S = 120.0  # live rows wait this long at most for the readings that fix the ping interval
RECENT_S = 60.0  # the stepper keeps the check codes of this much of the stepped log (``live``'s status)


def first_change(a: np.ndarray, old: np.ndarray) -> int | None:
    """The first row where the float arrays ``a`` and ``old`` (as long) differ in
    any bit (None: none; a NaN equals the same NaN)."""
    x, y = np.asarray(a, float).view(np.int64), np.asarray(old, float).view(np.int64)
    if np.array_equal(x, y):  # the common case, at memory speed
        return None
    return int(np.flatnonzero(x != y)[0])


class StackStepper:
    """``run_stack``'s rows of a log that grows, for ``live``: each ``advance`` is
    given the log so far and hands the rows new since the last pass to a
    ``WindowStepper`` (checks over the window they need, DVL logic and filters
    from their carried memory), so a pass costs its new rows and the checks'
    reach, not the log. The rows are those ``run_stack`` gives on the whole log,
    bit for bit, as long as the rows already given stay as they were: they do
    unless the ingest itself rewrites its history (a clock repair that moves
    earlier stamps). Each pass compares them (at memory speed), and the first
    change is kept in ``diverged`` (time, input), never hidden; so is a set-up
    judged again after rows were stepped with it (the ping interval once its
    first readings are all in, ``PING_WAIT_S`` at most; an instrument fact a later
    piece gave): (NaN, "options"); and at the last pass (``whole``) a heading the
    first pass did not see: (NaN, "heading"). ``has_tau``: fixed for the run, as
    a live stream cannot know it later."""

    def __init__(self, cfg: EstimatorConfig, model: VehicleModel, resolution: dict | None = None,
                 has_tau: tuple[bool, bool] = (False, False), instrument: dict | None = None):
        self.cfg, self.model, self.resolution, self.has_tau = cfg, model, resolution, tuple(has_tau)
        self.instrument = instrument
        self.window: WindowStepper | None = None
        self.fed = 0  # rows of the log given to the window
        self.k = 0  # rows stepped
        self.seen: dict = {}  # the given rows' inputs as they were (column -> pieces of values), to check against
        self.diverged: tuple[float, str] | None = None
        self._recent: list = []  # the check codes of the last ``RECENT_S`` stepped, in pieces (``recent``)

    def advance(self, df: pd.DataFrame, upto_t: float, whole: bool = False):
        """(estimates, innovations, DVL states) of the rows after the last call up to
        ``upto_t`` (tables as ``run_stack``'s), or None when there are none.
        ``whole``: the log is complete (the last pass): every row is stepped."""
        heading = self._start(df)
        self._check(df)
        if whole and heading != self.window.heading:
            self._diverged(float("nan"), "heading")
        return self._feed(df.iloc[self.fed:], upto_t, whole)

    def extend(self, rows, upto_t: float):
        """As ``advance`` for a log that only grows (``live.CaptureTail``'s pieces):
        ``rows`` (a table, or column -> values) are the log's rows after those
        given before, and a pass costs them and the checks' window alone. They are
        compared with the log at the next ``advance`` (the last pass)."""
        self._start(rows)
        rows = {c: x.copy() for c, x in columns_of(rows).items()}  # copies: kept to check against
        for c, x in rows.items():
            self.seen[c] = merged(self.seen.get(c, []) + [x])
        return self._feed(rows, upto_t, False)

    def _start(self, df) -> bool:
        """Whether ``df`` (a table, or column -> values) has a heading; the window is made at the first pass."""
        have = df if isinstance(df, dict) else df.columns
        heading = "psi" in have and bool(np.isfinite(np.asarray(df["psi"], float)).any())
        if self.window is None:
            self.window = WindowStepper(self.cfg, self.model, self.resolution, self.instrument, self.has_tau, heading,
                                        PING_WAIT_S)
        return heading

    def _feed(self, rows, upto_t: float, whole: bool):
        self.window.instrument = self.instrument
        got = self.window.feed(rows, final=whole, upto_t=upto_t)
        self.fed += len(rows["t"])
        if self.window.changed:
            self._diverged(float("nan"), self.window.changed)
        if got is None:
            return None
        est, inn, lock, checks, _ = got
        self.k += len(est)
        self._recent.append(checks)
        if len(self._recent) > 256:  # joined now and then even if no status asks for them
            _ = self.recent
        return est, inn, lock

    @property
    def recent(self) -> pd.DataFrame | None:
        """The check codes of the last ``RECENT_S`` stepped (t, check_*; None before
        any), joined when asked (the status, once a second), not at every pass."""
        if not self._recent:
            return None
        rec = pd.concat(self._recent, ignore_index=True) if len(self._recent) > 1 else self._recent[0]
        t = rec["t"].to_numpy(float)
        rec = rec[t >= t[-1] - RECENT_S].reset_index(drop=True)
        self._recent = [rec]
        return rec

    def _diverged(self, t: float, what: str) -> None:
        if self.diverged is None:
            self.diverged = (t, what)

    def _check(self, df: pd.DataFrame) -> None:
        """Whether the rows given before are as they were (keeps the first change)."""
        n = self.fed
        seen = {c: np.concatenate(v) if len(v) > 1 else v[0] for c, v in self.seen.items()}
        if n > len(df):
            self._diverged(float(seen["t"][-1]), "rows")
        first = None  # (row, input) of the earliest change
        pending = {}  # rows given but not stepped: their held inputs follow the log (a PLC trace that came since)
        for c in df.columns:
            a = df[c].to_numpy(float)
            old = seen.get(c)
            if old is not None and self.diverged is None and len(a) >= n and len(old) >= n:
                m = n if c in CHECKED or c == "t" else self.k  # what the checks or the filters have used
                i = first_change(a[:m], old[:m])
                if i is not None and (first is None or i < first[0]):
                    first = (i, c)
                if m < n and first_change(a[m:n], old[m:n]) is not None:
                    pending[c] = a[m:n]
            self.seen[c] = [a.copy()]
        if first is not None:
            self._diverged(float(df["t"].to_numpy(float)[first[0]]), first[1])
        if pending:
            self.window.follow(self.k, pending)

"""``dpreplay replay``: the DP system run offline on a Run.

Replaying a replayed Run replaces the derived streams; it never stacks them."""

from __future__ import annotations

import numpy as np
import pandas as pd
from dataclasses import asdict, replace

from dpreplay.control.stack import PILOT, has_dp_information, mode_events, run_control
from dpreplay.estimators.params import EstimatorConfig
from dpreplay.estimators.stack import INPUTS, innovation_flags, run_stack
from dpreplay.model.params import VehicleModel
from dpreplay.provenance import tool
from dpreplay.run import Run

DERIVED = ("checks", "dvl_lock", "estimates", "innovations", "smoothed", "control")


def without_derived(run: Run) -> Run:
    streams = {k: v for k, v in run.streams.items() if k not in DERIVED}
    flags = {k: v for k, v in run.flags.items() if k not in DERIVED}
    ev = run.events
    if len(ev):
        ev = ev[~ev["stream"].isin(DERIVED)].reset_index(drop=True)
    meta = {k: v for k, v in run.meta.items() if k != "replay"}
    return replace(run, streams=streams, flags=flags, events=ev, meta=meta)


def hold_onto(t_to: np.ndarray, t_from: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Zero-order hold of x(t_from) onto t_to (what the PLC last computed); NaN before."""
    ok = np.isfinite(x)
    t_from, x = t_from[ok], x[ok]
    i = np.searchsorted(t_from, t_to, side="right") - 1
    out = np.where(i >= 0, x[np.clip(i, 0, max(len(x) - 1, 0))] if len(x) else np.nan, np.nan)
    return out.astype(float)


def resolution_of(run: Run) -> dict:
    """The print step of the primary stream's signals (from its parser)."""
    return dict(run.meta.get("stream_meta", {}).get(run.primary or "", {}).get("resolution") or {})


def instrument_of(run: Run) -> dict:
    """What the primary stream's source says of its DVL (PD0: ``frequency_khz``,
    ``bt_pings``); {} when nothing (``estimators.instrument``)."""
    return dict(run.meta.get("stream_meta", {}).get(run.primary or "", {}).get("instrument") or {})


def estimator_inputs(run: Run) -> pd.DataFrame:
    """The estimator inputs on the primary stream's time base; signals the primary
    stream lacks (tau from a PLC trace) are held from the stream that has them."""
    return pd.DataFrame(estimator_columns(run))


def estimator_columns(run: Run) -> dict:
    """``estimator_inputs`` as column -> values (float arrays; ``live``'s passes
    skip the table)."""
    prim = run.primary
    if prim is None:
        return {"t": np.zeros(0)}
    base = run.streams[prim]
    t = base["t"].to_numpy(float)
    out = {"t": t}
    have = set(base.columns)
    for c in INPUTS + ("phi", "theta", "p", "q", "r", "acc_x", "acc_y", "acc_z", "mode") + PILOT:
        x = base[c].to_numpy(float) if c in have else signal_on(run, t, c)
        if x is not None:
            out[c] = x
    return out


def signal_on(run: Run, t: np.ndarray, c: str) -> np.ndarray | None:
    """Signal ``c`` on the primary stream's times ``t``: the primary stream's own
    values, else held from the recorded stream that has it; None where none has it."""
    base = run.streams.get(run.primary) if run.primary else None
    if base is not None and c in base.columns:
        return base[c].to_numpy(float)
    for name, df in run.streams.items():
        if name not in DERIVED and c in df.columns:
            return hold_onto(t, df["t"].to_numpy(float), df[c].to_numpy(float))
    return None


def _events(result) -> pd.DataFrame:
    return pd.DataFrame(result.events, columns=["t", "stream", "kind", "detail"])


CONTROL_MODES = ("auto", "hold", "off")


def runs_control(run: Run, inputs: pd.DataFrame, how: str) -> bool:
    """Whether ``replay`` runs the controller: ``auto`` where the Run says what the
    pilot did (a PLC trace with the mode or pilot inputs) or its rig declares a DP
    vehicle, ``hold`` always (holding station where the log starts: a
    counterfactual when the Run has no DP information), ``off`` never."""
    if how == "off":
        return False
    if how == "hold":
        return True
    return has_dp_information(inputs) or bool(run.meta.get("rig", {}).get("dp_vehicle"))


def recorded_settings(run: Run) -> dict:
    """The config values a Run says it was made with on top of the defaults (a
    simulation's vehicle, control and estimator settings), {} for a logged dive."""
    return dict((run.meta.get("simulation") or {}).get("settings") or {})


def replay(run: Run, cfg: EstimatorConfig, model: VehicleModel, smooth: bool = False, control=None,
           control_mode: str = "auto", applied: dict | None = None) -> Run:
    """Estimators (and, with a ControlConfig, controller and allocation, see
    ``runs_control``) on a Run; ``applied``: the config files and --set values
    that made the settings (``provenance.applied``), recorded with them."""
    run = without_derived(run)
    inputs = estimator_inputs(run)
    if len(inputs) == 0:
        return run.with_meta(replay={"variant": cfg.variant, "error": "the Run has no navigation stream"})
    res = run_stack(inputs, cfg, model, smooth, resolution_of(run), instrument_of(run))
    out = run.with_stream("checks", res.checks).with_stream("dvl_lock", res.dvl_lock)
    out = out.with_stream("estimates", res.estimates).with_stream("innovations", res.innovations,
                                                                    innovation_flags(res.innovations))
    if res.smoothed is not None:
        out = out.with_stream("smoothed", res.smoothed)
    ctrl_stats = None
    extra = []
    if control is not None and not runs_control(run, inputs, control_mode):
        control = None
    if control is not None:
        cdf, ctrl_stats = run_control(inputs, res.estimates, res.dvl_lock["dvl_state"].to_numpy(), control, model)
        out = out.with_stream("control", cdf)
        extra = mode_events(cdf["t"].to_numpy(), cdf["mode"].to_numpy())
    ev = pd.concat([out.events, _events(res), pd.DataFrame(extra, columns=["t", "stream", "kind", "detail"])],
                   ignore_index=True)
    ev = ev.sort_values("t", kind="stable").reset_index(drop=True)
    out = replace(out, events=ev)
    used_tau = [c for c in ("tau_X", "tau_Y", "tau_Z") if c in inputs.columns]
    return out.with_meta(replay={
        "by": tool(),
        "applied": applied,
        "variant": cfg.variant,
        "smoothed": bool(smooth),
        "config": asdict(cfg),
        "vehicle": model.name,
        "outfits": list(model.outfits),
        "tau_from_run": used_tau,
        "horizontal_model": res.diagnostics.get("horizontal_model"),
        "diagnostics": res.diagnostics,
        **({"control": {"config": asdict(control), **ctrl_stats}} if control is not None else {}),
    })

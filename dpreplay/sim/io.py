"""Writing a simulation to disk: the edge where the simulator meets files."""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, replace

import pandas as pd

from dpreplay.config import control_settings, replay_settings, layered, rig_from_dict, to_toml, _toml_value
from dpreplay.ingest import ingest_files
from dpreplay.io.files import atomic_output
from dpreplay.io.mcapio import save_run, load_run
from dpreplay.model.thrusters import configuration_matrix
from dpreplay.provenance import applied
from dpreplay.sim.scenarios import TAU_NAMES, run_scenario, rig_toml, SCENARIOS
from dpreplay.sim.trials import Trial, plc_signals, run_trial, TRIALS


def _write_text(path: str, text: str) -> None:
    with atomic_output(path) as fh:
        fh.write(text.encode())


def write_simulation(sc, output: str, *, seed: int, duration_s, rate_hz: float, latitude_deg: float, spec_name: str,
                     configs=(), sets=(), run_out: str | None = None, variant: str | None = None, plant=None,
                     thrust_gain=None) -> dict:
    """Simulate ``sc`` (an open-loop Scenario or a closed-loop Trial) and write the
    TOGSNAV log, the PLC trace, the truth and the rig file that ingests them.
    ``plant``: the true vehicle when it differs from the model (a drifted one);
    ``thrust_gain``: per thruster, the thrust it gives per commanded thrust."""
    est, model = replay_settings(configs, sets, variant)
    if isinstance(sc, Trial):
        ctrl = control_settings(configs, sets, variant, base_overrides=sc.control)
        res = run_trial(sc, model, seed=seed, rate_hz=rate_hz, latitude_deg=latitude_deg, duration_s=duration_s,
                        spec_name=spec_name, est=est, ctrl=ctrl, plant=plant, thrust_gain=thrust_gain)
        signals = plc_signals(model)
    else:  # flown by a pilot on the true state: the plant is the vehicle, thrust as commanded
        res = run_scenario(sc, plant or model, seed=seed, rate_hz=rate_hz, latitude_deg=latitude_deg,
                           duration_s=duration_s, spec_name=spec_name)
        signals = TAU_NAMES + ("psi",)

    return save_result(res, sc, output, rate_hz=rate_hz, latitude_deg=latitude_deg, spec_name=spec_name,
                       signals=signals, run_out=run_out, seed=seed, variant=est.variant, applied=applied(configs, sets),
                       settings=layered(configs, sets)[0])


def save_result(res, sc, output: str, *, rate_hz: float, latitude_deg: float, spec_name: str, signals, run_out=None,
                seed: int = 0, variant: str = "corrected", applied: dict | None = None, settings: dict | None = None) -> dict:
    """Write a SimResult: log, truth, PLC trace, rig file, and optionally the ingested Run.
    ``settings``: the config values the simulation flew with on top of the defaults
    (vehicle, control, estimators), written beside the log as ``<stem>.settings.toml``
    (the rig file names it) and recorded in the Run, whose replay starts from them;
    ``applied``: the config files and --set values they came from."""
    stem = output[:-4] if output.endswith((".log", ".txt")) else output
    paths = {"log": output, "truth": f"{stem}.truth.csv", "plc": f"{stem}.plc.csv", "rig": f"{stem}.rig.toml"}
    _write_text(paths["log"], "\n".join(res.lines) + "\n")
    _write_text(paths["truth"], res.truth.to_csv(index=False, float_format="%.9g"))
    _write_text(paths["plc"], f"# simulated PLC data trace, scenario {sc.name}, seed {seed}\n" + res.plc.to_csv(index=False))
    rig_text = rig_toml(sc, rate_hz, latitude_deg, spec_name, signals)
    if settings:
        paths["settings"] = f"{stem}.settings.toml"
        _write_text(paths["settings"], to_toml(settings, f"the settings dpreplay simulate {sc.name} flew with (on top of "
                                                         "the defaults): replay --config this file to use them again"))
        rig_text = (f"# flown with the settings in {os.path.basename(paths['settings'])} (vehicle, control, "
                    "estimators); a Run made by simulate --run records them\n" + rig_text)
    _write_text(paths["rig"], rig_text)
    if run_out:
        rig = rig_from_dict(tomllib.loads(rig_text), paths["rig"])
        run = ingest_files([paths["log"], paths["plc"]], rig)
        run = run.with_meta(simulation={"scenario": sc.name, "test": sc.test, "seed": seed, "variant": variant,
                                        "truth": os.path.basename(paths["truth"]), "applied": applied,
                                        "settings": settings or {}})
        save_run(run, run_out)
        paths["run"] = run_out
    return paths


FLEET_SCENARIOS = ("station_keeping_seabed", "drift", "heading_new", "depth")


@dataclass(frozen=True)
class PlantDrift:
    """Slow changes of the simulated vehicle over a fleet's dates: every damping
    coefficient grows by ``damping`` (relative) from the first dive to the last,
    linearly (fouling); thruster ``thruster`` (1-based) gives ``1 - loss`` of its
    thrust from ``from_date`` on."""

    damping: float = 0.0
    thruster: int | None = None
    loss: float = 0.0
    from_date: str | None = None

    def plant(self, model, share: float):
        f = 1.0 + self.damping * share
        return replace(model, D_l=tuple(f * x for x in model.D_l), D_q=tuple(f * x for x in model.D_q),
                       D_q_neg=tuple(f * x for x in model.D_q_neg))

    def gains(self, n: int, date) -> list:
        g = [1.0] * n
        if self.thruster and (self.from_date is None or str(date) >= self.from_date):
            g[self.thruster - 1] = 1.0 - self.loss
        return g


def all_scenarios() -> dict:
    """Every scenario ``simulate`` knows by name: the open-loop ones (flown on the
    true state) and the ch. 8 trials (closed loop)."""
    return {**SCENARIOS, **TRIALS}


def write_fleet(n: int, outdir: str, *, seed: int, duration_s: float | None = 60.0, broken: bool = True,
                start_date: str = "2026-01-05", scenarios=FLEET_SCENARIOS, vehicles=("rov-a", "rov-b"),
                drift: PlantDrift = PlantDrift(), prefix: str = "dive") -> str:
    """``n`` simulated dives of the ch. 8 ``scenarios`` (in turn), one folder each, one
    dive a week, the vehicles in turn, and ``outdir/manifest.toml``; the plant drifts
    as ``drift`` says (the manifest notes the true values per dive); with ``broken``
    the last dive's log is line noise (a batch must report it and go on). The
    manifest's path is returned."""
    every = all_scenarios()
    _, model = replay_settings()
    lines = ["# a simulated fleet (dpreplay simulate --fleet): one [[dive]] per dive folder", ""]
    day0 = pd.Timestamp(start_date)
    for i in range(n):
        name = scenarios[i % len(scenarios)]
        dive = f"{prefix}-{i + 1:03d}"
        folder = os.path.join(outdir, dive)
        os.makedirs(folder, exist_ok=True)
        log = os.path.join(folder, f"{dive}.log")
        date = (day0 + pd.Timedelta(days=7 * i)).date().isoformat()
        share = i / (n - 1) if n > 1 else 0.0
        gains = drift.gains(configuration_matrix(model.thrusters).shape[1], date)
        paths = write_simulation(every[name], log, seed=seed + i, duration_s=duration_s, rate_hz=10.0,
                                 latitude_deg=58.5, spec_name="ikm1", plant=drift.plant(model, share), thrust_gain=gains)
        if broken and i == n - 1:
            with atomic_output(log) as fh:  # line noise at the wrong baud rate: nothing a parser accepts
                fh.write(bytes((37 * k + 11) % 256 for k in range(20000)))
        files = [os.path.relpath(paths[k], outdir) for k in ("log", "plc") if os.path.exists(paths[k])]
        entry = {"id": dive, "files": files, "rig": os.path.relpath(paths["rig"], outdir),
                 "vehicle": vehicles[i % len(vehicles)], "test": name, "date": date}
        truth = f"# true plant: damping x{1.0 + drift.damping * share:.4f} of the vehicle file" + (
            f", thruster {drift.thruster} gain {gains[drift.thruster - 1]:g}" if drift.thruster else "")
        lines += [truth, "[[dive]]"] + [f"{k} = {_toml_value(v)}" for k, v in entry.items()] + [""]
    path = os.path.join(outdir, "manifest.toml")
    with atomic_output(path) as fh:
        fh.write("\n".join(lines).encode())
    return path


def trial_run(tr, folder: str, model, est, ctrl, seed: int = 0, name: str = "dive"):
    """A closed-loop trial flown with ``ctrl``, written to ``folder`` (log, PLC trace,
    truth, rig) and ingested from those files: the Run a dive with a PLC trace gives."""
    res = run_trial(tr, model, seed=seed, est=est, ctrl=ctrl)
    stem = os.path.join(folder, name)
    save_result(res, tr, f"{stem}.log", rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1", signals=plc_signals(model),
                run_out=f"{stem}.mcap", seed=seed)
    return load_run(f"{stem}.mcap")

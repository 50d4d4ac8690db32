"""``dpreplay simulate``."""

from __future__ import annotations

import datetime
import os

import click

from dpreplay.bounds import Bound
from dpreplay.commands._options import (CONTEXT, json_option, LATITUDE, not_an_input, Number, RATE, RUN_OUT, SEED,
    string_format)
from dpreplay.commands._output import emit_json
from dpreplay.progress import Progress
from dpreplay.sim.io import all_scenarios, FLEET_SCENARIOS, PlantDrift, write_fleet, write_simulation
from dpreplay.sim.scenarios import SIM_DT
from dpreplay.sim.trials import log_step


def _thruster_loss(text: str | None) -> dict:
    """--thruster-loss N:SHARE:DATE as PlantDrift fields."""
    if not text:
        return {}
    parts = text.split(":")
    try:
        n, share = int(parts[0]), float(parts[1])
        date = parts[2] if len(parts) > 2 and parts[2] else None
        if date:
            datetime.date.fromisoformat(date)
    except (ValueError, IndexError):
        raise click.UsageError(f"--thruster-loss {text}: expected N:SHARE:DATE, e.g. 5:0.3:2026-03-01") from None
    if not 1 <= n <= 64 or not 0.0 <= share <= 1.0:
        raise click.UsageError(f"--thruster-loss {text}: the thruster is 1-based and the share within 0 to 1")
    return {"thruster": n, "loss": share, "from_date": date}


@click.command(context_settings=CONTEXT)
@click.argument("scenario", required=False)
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="TOGSNAV log to write; LOG.truth.csv, LOG.plc.csv and LOG.rig.toml go next to it.")
@click.option("--run", "run_out", type=RUN_OUT, help="Also ingest the log and PLC trace into this Run (.mcap).")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Random seed: the same seed writes the same files.")
@click.option("--duration", type=Number(Bound(lo=0.0, lo_open=True, hi=30 * 86400.0, unit="s")), help="Seconds to simulate (default: the scenario's).")
@click.option("--rate", type=RATE, default=10.0, show_default=True, help="Log rate in Hz.")
@click.option("--latitude", type=LATITUDE, default=58.5, show_default=True, help="Site latitude (pressure from depth, gravity).")
@string_format(default="ikm1", show_default=True)
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Vehicle/config TOML (the simulated plant).")
@click.option("--set", "sets", multiple=True, help="Override a config value, e.g. --set vehicle.outfits='[\"skid\"]'.")
@click.option("--variant", type=click.Choice(["corrected", "as-flown"]), help="Estimators and controller flown in closed loop (default corrected).")
@click.option("--list", "list_", is_flag=True, help="List the scenarios and exit.")
@click.option("--fleet", type=click.IntRange(1, 10000), help="Write N dives of the ch. 8 scenarios (or of SCENARIO) into "
              "the folder -o, one folder per dive, with a manifest.toml for `dpreplay batch` (60 s each, SCENARIO's "
              "own duration, or --duration).")
@click.option("--no-broken", is_flag=True, help="With --fleet: leave out the deliberately broken dive.")
@click.option("--vehicles", type=click.IntRange(1, 26), default=2, show_default=True,
              help="With --fleet: the dives go to this many vehicles in turn (rov-a, rov-b, ...).")
@click.option("--damping-drift", type=Number(Bound(lo=-0.9, hi=10.0, unit="relative")), default=0.0,
              help="With --fleet: the plant's damping grows by this share from the first dive to the last (fouling: 0.15).")
@click.option("--thruster-loss", metavar="N:SHARE:DATE",
              help="With --fleet: thruster N gives 1 - SHARE of its thrust from DATE on (5:0.3:2026-03-01).")
@json_option("Print what was written as JSON.")
def simulate(scenario, output, run_out, seed, duration, rate, latitude, fmt, configs, sets, variant, list_, fleet,
             no_broken, vehicles, damping_drift, thruster_loss, as_json):
    """Simulate a sea-trial scenario and write what the TOGSNAV would have logged.

    \b
    Scenarios (thesis ch. 8.1.3), see --list. Estimator tests, flown by a pilot:
      drift    vehicle gripped to an installation: estimates must not drift
      tour     a 30 m x 15 m tour with a DVL outage, back to the start point
      descent  descent from 5 m to 45 m; the DVL finds the bottom on the way
    Controller tests, flown in closed loop by dpreplay's DP system:
      heading_old, heading_new, depth, depth_rate, roll_pitch, force_control,
      station_keeping_seabed, station_keeping_wave_zone,
      station_keeping_varying_depth, forced_disturbance

    \b
    Example:
      dpreplay simulate tour -o tour.log --run tour.mcap --seed 1
      dpreplay replay tour.mcap -o tour-replayed.mcap

    The truth (position, velocity, current, forces) goes to LOG.truth.csv.
    """
    if log_step(rate) is None:
        raise click.UsageError(f"--rate {rate:g}: the simulated plant steps at {1 / SIM_DT:g} Hz and the log samples "
                               "it, so the rate must be that divided by a whole number (50, 25, 12.5, 10, 5, ... Hz)")
    SCENARIOS = all_scenarios()
    if fleet:
        if not output:
            raise click.UsageError("give -o DIR, the folder the fleet's dives go to")

        if os.path.exists(output) and not os.path.isdir(output):
            raise click.UsageError(f"{output}: exists and is not a folder")
        os.makedirs(output, exist_ok=True)

        drift = PlantDrift(damping=damping_drift, **_thruster_loss(thruster_loss))
        if scenario is not None and scenario not in SCENARIOS:
            raise click.UsageError(f"unknown scenario '{scenario}' (see --list)")
        path = write_fleet(fleet, output, seed=seed, duration_s=duration or (None if scenario else 60.0), broken=not no_broken,
                           scenarios=(scenario,) if scenario else FLEET_SCENARIOS,
                           vehicles=tuple(f"rov-{chr(97 + i)}" for i in range(vehicles)), drift=drift)
        if not emit_json(as_json, {"manifest": path, "dives": fleet}):
            click.echo(f"wrote {fleet} dives and {path}")
        return
    if list_ and emit_json(as_json, [{"name": s.name, "test": s.test, "description": s.description}
                                 for s in SCENARIOS.values()]):
        return
    if list_ or scenario is None:
        for s in SCENARIOS.values():
            click.echo(f"{s.name:30s} {s.test}: {s.description}")
        if not list_:
            raise click.UsageError("give a SCENARIO (one of the above) and -o LOG")
        return
    if scenario not in SCENARIOS:
        raise click.UsageError(f"unknown scenario '{scenario}' (known: {', '.join(SCENARIOS)})")
    if not output:
        raise click.UsageError("give -o LOG, the TOGSNAV log to write")
    if output.lower().endswith((".mcap", ".rrd", ".parquet", ".html", ".toml", ".csv")):
        raise click.UsageError(f"-o {output}: -o is the TOGSNAV text log (LOG.log or LOG.txt); the Run goes to --run X.mcap")
    not_an_input(output, *configs)
    not_an_input(run_out, *configs)

    with Progress("simulate", 1, quiet=as_json == "-") as bar:  # one step: the line says what runs and how long it took
        bar.update(0, f"{scenario}: {SCENARIOS[scenario].test}")
        written = write_simulation(SCENARIOS[scenario], output, seed=seed, duration_s=duration, rate_hz=rate,
                                   latitude_deg=latitude, spec_name=fmt, configs=configs, sets=sets, run_out=run_out,
                                   variant=variant)
        bar.update(1, "written")
    if emit_json(as_json, written):
        return
    for k, v in written.items():
        click.echo(f"{k}: {v}")

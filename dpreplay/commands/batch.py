"""``dpreplay batch``."""

from __future__ import annotations

import os
import sys

import click
import pandas as pd

from dpreplay.commands._options import CONTEXT, json_option, not_an_input
from dpreplay.commands._output import emit_json
from dpreplay.config import replay_settings
from dpreplay.fleet import dask_client, fleet_frame, read_manifest, run_fleet, TUNE_TARGETS
from dpreplay.io.files import atomic_output
from dpreplay.progress import Progress
from dpreplay.provenance import applied, generated, of_files, of_settings
from dpreplay.report.fleet import fleet_html, fleet_trends


@click.command(context_settings=CONTEXT)
@click.argument("manifest", type=click.Path(exists=True))
@click.option("-o", "--output", "outdir", required=True, type=click.Path(file_okay=False),
              help="Folder for the dives' outputs (OUTDIR/<dive id>/run.mcap, report.html) and the fleet's.")
@click.option("--scheduler", default="local", show_default=True,
              help="local: a Dask LocalCluster on this machine; or tcp://HOST:8786, a running Dask scheduler.")
@click.option("--workers", type=click.IntRange(1, 512), help="Worker processes of the local cluster [one per core].")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False),
              help="Config TOML or tune fragment for every dive's replay; several are applied in order.")
@click.option("--set", "sets", multiple=True, help="Override a config value for every dive.")
@click.option("--force", is_flag=True, help="Redo dives whose outputs are up to date.")
@click.option("--no-reports", is_flag=True, help="No report.html per dive (the fleet table and fleet.html are written): "
              "drawing a short dive's figures takes longer than replaying it.")
@click.option("--tune", "tune_targets", default="", metavar="ekf,damping",
              help="Fit these per dive (tune --target): fragments OUTDIR/<dive id>/tune-<target>.toml, the values "
                   "and their uncertainties in the fleet table, and their trends over date.")
@json_option("Print the fleet summary as JSON.")
def batch(manifest, outdir, scheduler, workers, configs, sets, force, no_reports, tune_targets, as_json):
    """A fleet's dives on Dask: per dive ingest -> replay -> metrics -> report,
    then the fleet table and report.

    \b
    MANIFEST is a TOML file of [[dive]] tables, a CSV file, or a folder with one
    folder per dive (datasets/fleet-manifest.toml shows the fields: id, files,
    rig, vehicle, test, date). Outputs:
      OUTDIR/<dive id>/run.mcap, report.html, dive.json (tune-<target>.toml)
      OUTDIR/fleet.parquet   one row per dive: metrics, levels, diagnostics,
                             fitted values (--tune), failures
      OUTDIR/fleet.html      trends over date per vehicle, distributions, dives

    \b
    A dive whose inputs (sha256), settings and dpreplay version match its
    dive.json is skipped (--force redoes it): an interrupted batch started again
    finishes the rest. A dive that fails is recorded with its stage and message
    and the others go on; the exit status is 1 when any dive failed.

    \b
    Example:
      dpreplay simulate --fleet 6 -o fleet --seed 1
      dpreplay batch fleet/manifest.toml -o fleet-out --workers 2
    A cluster: `dask scheduler` on one machine, `dask worker tcp://HOST:8786` on
    the others (dpreplay installed), then --scheduler tcp://HOST:8786 (docs/fleet.md).
    """
    targets = tuple(t.strip() for t in tune_targets.split(",") if t.strip())
    bad = [t for t in targets if t not in TUNE_TARGETS]
    if bad:
        raise click.UsageError(f"--tune {bad[0]}: a batch fits {', '.join(TUNE_TARGETS)} per dive")
    dives = read_manifest(manifest)
    replay_settings(configs, sets)  # a wrong setting is refused before any dive starts
    if os.path.exists(outdir) and not os.path.isdir(outdir):
        raise click.UsageError(f"{outdir}: exists and is not a folder")
    os.makedirs(outdir, exist_ok=True)
    not_an_input(os.path.join(outdir, "fleet.html"), manifest)
    counts = {"done": 0, "skipped": 0, "failed": 0}
    with dask_client(scheduler, workers) as client:
        if as_json != "-":
            click.echo(f"{len(dives)} dives on {scheduler}; Dask dashboard: {client.dashboard_link}", err=True)
        with Progress("dives", len(dives), quiet=as_json == "-") as bar:
            def progress(row):
                counts[row["status"]] += 1
                bar.update(1, ", ".join(f"{k} {v}" for k, v in counts.items()))

            rows = run_fleet(dives, os.path.abspath(outdir), client, configs, sets, force, progress, targets,
                             reports=not no_reports)
    df = fleet_frame(rows)
    trends = fleet_trends(df)
    with atomic_output(os.path.join(outdir, "fleet.parquet")) as fh:
        typed = df.assign(date=pd.to_datetime(df["date"], errors="coerce"))  # a date, not text, for a reader's filters
        typed.astype({c: "string" for c in typed.columns if typed[c].dtype == object}).to_parquet(fh, index=False)
    trace = dict(generated() + of_files([manifest], "manifest") + of_settings(applied(configs, sets), "settings for every dive"))
    with atomic_output(os.path.join(outdir, "fleet.html")) as fh:
        fh.write(fleet_html(df, trends, trace.items()).encode())
    failed = df[df["status"] == "failed"]
    if not emit_json(as_json, {"dives": len(df), **counts, "failed_dives": failed[["id", "stage", "error"]].to_dict("records"),
                           "trends": trends, "trace": trace}):
        click.echo(f"wrote {outdir}/fleet.parquet and fleet.html: {counts['done']} done, {counts['skipped']} up to date, "
                   f"{counts['failed']} failed")
        for r in failed.itertuples():
            click.echo(f"  failed {r.id} at {r.stage}: {r.error}")
    if len(failed):
        sys.exit(1)

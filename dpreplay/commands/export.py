"""``dpreplay export``."""

from __future__ import annotations

import click

from dpreplay.commands._options import CONTEXT, not_an_input, Output, salvage_option
from dpreplay.commands._runs import load
from dpreplay.export.table import column_names, load_arguments, sample_table, write_csv, write_parquet
from dpreplay.io.files import atomic_output, atomic_path
from dpreplay.io.mcapio import load_run


@click.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", type=Output(".csv", ".parquet", what="a table"), help="OUT.csv or OUT.parquet.")
@click.option("--columns", help="Comma-separated signal names to export (default: all). A name two streams carry is "
              "name@stream outside the reference stream (tau_X@control).")
@click.option("--align", type=click.Choice(["nearest", "hold", "none"]), default="nearest", show_default=True,
              help="Streams sampled at other instants: nearest sample (within half its interval), last sample "
                   "held, or none (one row per instant of any stream, NaN elsewhere).")
@click.option("--on", "on", metavar="STREAM", help="Reference stream whose instants are the rows (default: the "
              "navigation stream).")
@click.option("--flags", is_flag=True, help="Add why_<column>: the Invalid code of every NaN (0 valid).")
@click.option("--units", is_flag=True, help="CSV: units in the header names, 'psi [rad]' (Parquet always has them in "
              "its schema metadata).")
@click.option("--rerun", "rrd", type=Output(".rrd", what="a Rerun recording"), help="Write a Rerun recording (.rrd): 3D pose, track, setpoint, seabed, all series.")
@salvage_option
def export(run, output, columns, align, on, flags, units, rrd, salvage):
    """Write a Run as one table, or as a Rerun recording to scrub through.

    The table has one row per sample instant: t [s from the Run's start], time
    (UTC), the signals in SI units (angles in rad) with their dtypes kept:
    \b
      dpreplay export dive.mcap -o dive.parquet --columns psi,depth,u_bt,v_bt,altitude
      dpreplay export dive-replayed.mcap -o dive.csv --columns N_hat,E_hat,tau_X@control --units
      dpreplay export dive-replayed.mcap --rerun dive.rrd && rerun dive.rrd
    """
    not_an_input(output, run)
    not_an_input(rrd, run)
    if not output and not rrd:
        raise click.UsageError("give -o OUT.csv|OUT.parquet and/or --rerun OUT.rrd")
    cols = [c.strip() for c in columns.split(",") if c.strip()] if columns else None
    only, names = ({}, None) if rrd else load_arguments(run, cols, on)
    r = load(run, load_run, salvage=salvage, raw=False, **only)
    if rrd:
        from dpreplay.export.rerun import write_rrd  # rerun-sdk (0.4 s to import) only for --rerun

        with atomic_path(rrd) as tmp:
            ents = write_rrd(r, tmp)
        click.echo(f"wrote {rrd}: {len(ents)} entities" + ("" if "estimates" in r.streams else " (not replayed: raw series only)"))
        if not output:
            return
    try:
        table, notes = sample_table(r, cols, align, on, flags, names)
    except KeyError as e:
        raise click.UsageError(f"--columns/--on: no {e.args[0]} (signals: {', '.join(column_names(r, on))}; "
                               f"streams: {', '.join(r.streams)})")
    with atomic_output(output) as fh:
        if output.lower().endswith(".csv"):
            write_csv(table, notes, fh, units)
        else:
            write_parquet(table, notes, fh)
    click.echo(f"wrote {output}: {len(table)} rows (align {align}), {len(table.columns)} columns")

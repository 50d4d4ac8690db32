"""``dpreplay ingest``."""

from __future__ import annotations

import os
import sys

import click

from dpreplay.commands._options import (CONTEXT, FORMAT_SPEC, json_option, LATITUDE, NOMINAL_RATE, not_an_input,
    RUN_OUT, string_format)
from dpreplay.commands._output import emit_json, print_counts
from dpreplay.config import load_rig, rig_with
from dpreplay.ingest import ingest_files, summarize
from dpreplay.io.mcapio import save_run
from dpreplay.progress import Progress


@click.command(context_settings=CONTEXT)
@click.argument("raw", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=RUN_OUT, help="Run file to write (.mcap).")
@click.option("--rig", type=click.Path(exists=True, dir_okay=False), help="Rig TOML: site latitude, string format, units, PLC mapping.")
@FORMAT_SPEC
@string_format(help="A built-in string format (default: found from the content).")
@NOMINAL_RATE
@click.option("--latitude", type=LATITUDE, help="Site latitude in degrees for the UNESCO pressure-to-depth formula.")
@json_option("Print the summary as JSON.")
def ingest(raw, output, rig, format_spec, fmt, rate, latitude, as_json):
    """Parse raw logs of one dive into a Run.

    RAW are TOGSNAV serial captures (lines may start with a logger timestamp,
    Unix seconds or ISO 8601), RDI PD0 files, and PLC data-trace CSVs (these need
    a [plc] mapping in --rig). The format of each file is found from its content;
    --format or --format-spec forces a TOGSNAV string format for all text files.

    Every line is accepted or rejected with a reason; the summary gives the counts.
    """
    not_an_input(output, *raw)

    if fmt and format_spec:
        raise click.UsageError("give --format or --format-spec, not both")
    cfg = rig_with(load_rig(rig), rate_hz=rate, latitude_deg=latitude, fmt=fmt, format_spec=format_spec)
    with Progress("parsing", len(raw), quiet=as_json == "-") as bar:
        run = ingest_files(list(raw), cfg, progress=lambda p: bar.update(1, os.path.basename(p)))
    save_run(run, output)
    s = summarize(run)
    if not emit_json(as_json, s):
        click.echo(f"wrote {output}")
        print_counts(s)
    if s["lines_accepted"] == 0:
        click.echo(f"dpreplay: no line of {', '.join(raw)} was accepted ({'see the reasons above' if as_json != '-' else 'rejected_by_reason'}); "
                   f"{output} holds the raw bytes and the rejections only", err=True)
        sys.exit(1)

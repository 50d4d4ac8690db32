"""The ``dpreplay`` command line: thin wrappers that parse arguments, call one
library function, and print or write. Exit status: 0 ok, 1 unusable data,
2 wrong command line or configuration."""

from __future__ import annotations

import json
import os
import sys

import click

from dpreplay import __version__
from dpreplay.errors import DpreplayError

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


def _fail(e: DpreplayError):
    click.echo(f"dpreplay: {e}", err=True)
    sys.exit(e.exit_code)


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except DpreplayError as e:
            _fail(e)


@click.group(cls=_Group, context_settings=CONTEXT)
@click.version_option(__version__, prog_name="dpreplay")
def main():
    """Replay, analyse and tune ROV dynamic-positioning logs.

    \b
    A typical session:
      dpreplay ingest capture.log dvl.pd0 -o dive.mcap --rig rig.toml
      dpreplay info dive.mcap
      dpreplay export dive.mcap -o dive.parquet

    A Run (.mcap) opens in Foxglove: one channel per sensor group, the raw lines
    on /raw/<source>, parser statistics in the metadata.
    """


@main.command(context_settings=CONTEXT)
@click.argument("raw", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Run file to write (.mcap).")
@click.option("--rig", type=click.Path(exists=True, dir_okay=False), help="Rig TOML: site latitude, string format, units, PLC mapping.")
@click.option("--format-spec", "format_spec", type=click.Path(exists=True, dir_okay=False), help="File with a TOGSNAV custom-string spec, e.g. $X,%hea:f06.2%,...")
@click.option("--format", "fmt", type=click.Choice(["ikm1", "ikm1-fig41", "tgnav"]), help="A built-in string format (default: found from the content).")
@click.option("--rate", type=float, help="Nominal output rate in Hz for lines without timestamps [10].")
@click.option("--latitude", type=float, help="Site latitude in degrees for the UNESCO pressure-to-depth formula.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def ingest(raw, output, rig, format_spec, fmt, rate, latitude, as_json):
    """Parse raw logs of one dive into a Run.

    RAW are TOGSNAV serial captures (lines may start with a logger timestamp,
    Unix seconds or ISO 8601), RDI PD0 files, and PLC data-trace CSVs (these need
    a [plc] mapping in --rig). The format of each file is found from its content;
    --format or --format-spec forces a TOGSNAV string format for all text files.

    Every line is accepted or rejected with a reason; the summary gives the counts.
    """
    from dpreplay.config import load_rig, rig_with
    from dpreplay.ingest import ingest_files, summarize
    from dpreplay.io.mcapio import save_run

    if fmt and format_spec:
        raise click.UsageError("give --format or --format-spec, not both")
    cfg = rig_with(load_rig(rig), rate_hz=rate, latitude_deg=latitude, fmt=fmt, format_spec=format_spec)
    show = sys.stderr.isatty() and not as_json
    with click.progressbar(length=len(raw), label="parsing", file=sys.stderr, hidden=not show) as bar:
        run = ingest_files(list(raw), cfg, progress=lambda _p: bar.update(1))
    save_run(run, output)
    s = summarize(run)
    if as_json:
        click.echo(json.dumps(s, indent=2, default=str))
        return
    click.echo(f"wrote {output}")
    _print_counts(s)
    if s["lines_accepted"] == 0:
        click.echo("warning: no line of the input was accepted; see the reasons above", err=True)


def _print_counts(s: dict) -> None:
    click.echo(f"lines: {s['lines_total']} read, {s['lines_accepted']} accepted, {s['lines_rejected']} rejected")
    for reason, n in s["rejected_by_reason"].items():
        click.echo(f"  {n:>8}  {reason}")


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object (lines_total, lines_accepted, lines_rejected, rejected_by_reason, streams, ...).")
def info(run, as_json):
    """Sources, time span, rates, signals, bottom lock and parser statistics of a Run."""
    from dpreplay.ingest import summarize
    from dpreplay.io.mcapio import load_run

    r = _load(run, load_run, raw=False)
    s = summarize(r)
    if as_json:
        click.echo(json.dumps(s, indent=2, default=str))
        return
    click.echo(f"{run}: start {s['start_time_utc'] or 'unknown (no timestamps)'}")
    for src in s["sources"]:
        click.echo(f"  source {src['id']}: {src['path']} [{src['kind']}] sha256 {src['sha256'][:16]}... ({src['detected']})")
    _print_counts(s)
    for name, st in s["streams"].items():
        rate = f"{st['rate_hz']:.2f} Hz" if st["rate_hz"] else "-"
        click.echo(f"stream {name}: {st['rows']} rows, {st['duration_s']:.1f} s, {rate} ({st['time_source']}), {st['gaps']} gaps, longest {st['longest_gap_s']:.2f} s")
        if "bottom_lock" in st:
            bl = st["bottom_lock"]
            click.echo(f"  bottom lock {100 * bl['share']:.1f}% of samples, {bl['dropouts']} dropouts, longest {bl['longest_dropout_s']:.1f} s")
        sig = ", ".join(f"{k} {100 * v['valid_share']:.0f}%" for k, v in st["signals"].items())
        click.echo(f"  signals (valid share): {sig}")


def _load(path, load_run, **kw):
    try:
        return load_run(path, **kw)
    except (ValueError, KeyError) as e:
        raise click.UsageError(f"{path} is not a dpreplay Run ({e})")
    except Exception as e:  # a damaged MCAP file
        raise click.UsageError(f"{path} cannot be read as MCAP ({type(e).__name__}: {e})")


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="OUT.csv or OUT.parquet.")
@click.option("--columns", help="Comma-separated signal names to export (default: all).")
def export(run, output, columns):
    """Write the signal table of a Run: a t column (s from the Run's start) and the catalogue names."""
    from dpreplay.io.mcapio import atomic_output, load_run

    ext = os.path.splitext(output)[1].lower()
    if ext not in (".csv", ".parquet"):
        raise click.UsageError(f"{output}: the output must end in .csv or .parquet")
    r = _load(run, load_run, raw=False)
    cols = [c.strip() for c in columns.split(",") if c.strip()] if columns else None
    try:
        table = r.table(cols)
    except KeyError as e:
        raise click.UsageError(f"--columns: no signal named {e} (have: {', '.join(r.signals())})")
    with atomic_output(output) as fh:
        if ext == ".csv":
            table.to_csv(fh, index=False)
        else:
            table.to_parquet(fh, index=False)
    click.echo(f"wrote {output}: {len(table)} rows, {len(table.columns)} columns")


@main.command(context_settings=CONTEXT)
def formats():
    """The built-in TOGSNAV string formats and the custom-string identifiers."""
    from dpreplay.parsers.spec import BUILTIN, IDENTIFIERS, OPERATORS, builtin_spec

    for name in BUILTIN:
        s = builtin_spec(name)
        click.echo(f"{name}: {s.n_fields} fields\n  {s.text}")
    click.echo("\nidentifiers (app. F Table 10) -> dpreplay signal:")
    for code, i in IDENTIFIERS.items():
        click.echo(f"  {code}  {i.description} [{i.native_unit}] -> {i.signal}")
    click.echo("operators (Table 11): " + "; ".join(f"{k} {v}" for k, v in OPERATORS.items()))

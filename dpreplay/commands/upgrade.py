"""``dpreplay upgrade``."""

from __future__ import annotations

import click

from dpreplay.commands._options import CONTEXT, not_an_input, RUN_OUT, salvage_option
from dpreplay.commands._runs import load
from dpreplay.io.mcapio import FORMAT_VERSION, format_version, load_run, save_run


@click.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", type=RUN_OUT, required=True, help="The version-2 Run to write (not RUN itself).")
@salvage_option
def upgrade(run, output, salvage):
    """Rewrite a Run file of an older format version (1: dpreplay 0.1) as the
    current one (docs/run-format.md). Every value, flag, event and source byte is
    carried over; the input is left as it was.

    \b
      dpreplay upgrade old-dive.mcap -o dive.mcap
    """
    not_an_input(output, run)
    v = load(run, lambda p, **_: format_version(p), salvage=salvage)
    r = load(run, load_run, salvage=salvage)
    save_run(r, output)
    click.echo(f"wrote {output}: format version {v} -> {FORMAT_VERSION}, {len(r.streams)} streams, {len(r.sources)} sources")

"""``dpreplay layout``."""

from __future__ import annotations

import json

import click

from dpreplay.commands._options import CONTEXT, not_an_input, Output
from dpreplay.errors import DpreplayError
from dpreplay.export.layout import layout_for
from dpreplay.io.files import atomic_output
from dpreplay.io.mcapio import topic_fields


@click.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=Output(".json", what="a Foxglove layout", stdout=True),
              help="layout.json to write ('-' for standard output).")
def layout(run, output):
    """A Foxglove layout for this Run's topics.

    The shipped layout (3D vehicle on /vehicle/pose, position, velocity, depth,
    heading, innovations and NIS, generalized force, thrusters, control mode and
    DVL state, events) cut to what the Run holds: the navigation plots on its own
    stream (/togsnav or /pd0), one line per thruster the vehicle has, and a panel
    with nothing to draw left out (a Run not yet replayed has no estimates).
    In Foxglove: Layouts, Import from file.

    \b
      dpreplay layout dive-replayed.mcap -o dive-layout.json
    """
    not_an_input(output, run)

    try:
        topics, nav = topic_fields(run)
    except DpreplayError:
        raise
    except Exception as e:  # noqa: BLE001 - not an MCAP file at all
        raise click.UsageError(f"{run}: not a Run file ({type(e).__name__}: {e})") from None
    text = json.dumps(layout_for(topics, nav), indent=2) + "\n"
    if output == "-":
        click.echo(text, nl=False)
        return
    with atomic_output(output) as fh:
        fh.write(text.encode())
    n = sum("paths" in v or "topics" in v or "topicPath" in v for v in json.loads(text)["configById"].values())
    click.echo(f"wrote {output}: {n} panels for {', '.join(sorted(topics))}")

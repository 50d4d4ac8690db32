"""``dpreplay play``."""

from __future__ import annotations

import click

from dpreplay.bounds import Bound
from dpreplay.commands._options import CONTEXT, host_port, Number, RATE
from dpreplay.live import serve


@click.command(context_settings=CONTEXT)
@click.argument("log", type=click.Path(exists=True, dir_okay=False))
@click.option("--tcp", required=True, help="HOST:PORT to serve on (:0 picks a free port and prints it).")
@click.option("--speed", type=Number(Bound(lo=0.0, lo_open=True, hi=1e6)), default=1.0, show_default=True,
              help="Times real time.")
@click.option("--rate", type=RATE, default=10.0, show_default=True, help="Lines per second for lines without stamps.")
@click.option("--loop", is_flag=True, help="Start again from the top after the last line (until Ctrl-C).")
@click.option("--clients", type=click.IntRange(1, 1_000_000), default=1, show_default=True, help="Connections to serve, one after the other.")
def play(log, tcp, speed, rate, loop, clients):
    """Serve a recorded capture over TCP the way the TOGSNAV (or the DVL) would.

    The lines go out without their logger stamps, at the pace those stamps give
    (divided by --speed), or at --rate for lines without stamps; a PD0 capture
    goes out byte for byte, each ensemble at the pace of its own clock. The
    connection closes after the end. For tests, training and bench set-ups:
    \b
      dpreplay play dive.log --tcp 127.0.0.1:4001 --speed 20 &
      dpreplay live --tcp 127.0.0.1:4001 --record live.mcap
    """
    host, port = host_port(tcp, "--tcp", "127.0.0.1") if not tcp.endswith(":0") else (tcp[:-2] or "127.0.0.1", 0)
    with open(log, "rb") as fh:
        data = fh.read()
    serve(data, host, port, speed, rate, loop, ready=lambda p: click.echo(f"serving {log} on {host}:{p}", err=True),
          clients=clients)

"""``dpreplay info``."""

from __future__ import annotations

import click

from dpreplay.commands._options import CONTEXT, json_option, salvage_option
from dpreplay.commands._output import emit_json, print_counts, print_pd0
from dpreplay.commands._runs import load
from dpreplay.ingest import summarize
from dpreplay.io.mcapio import load_run, recorded_stats


@click.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@json_option("Print one JSON object (lines_total, lines_accepted, lines_rejected, rejected_by_reason, streams, ...).")
@salvage_option
def info(run, as_json, salvage):
    """Sources, time span, rates, signals, bottom lock and parser statistics of a Run."""
    stats = None if salvage else recorded_stats(run)  # nothing decoded when the file records them
    r = load(run, load_run, salvage=salvage, raw=False, **({"streams": []} if stats is not None else {}))
    s = summarize(r, stats)
    if emit_json(as_json, s):
        return
    click.echo(f"{run}: start {s['start_time_utc'] or 'unknown (no timestamps)'}")
    for note in s.get("salvaged_from", []):
        click.echo(f"  made from a salvaged Run, which left out: {note}")
    for src in s["sources"]:
        click.echo(f"  source {src['id']}: {src['path']} [{src['kind']}] sha256 {src['sha256'][:16]}... ({src['detected']})")
        if src.get("coordinates"):
            print_pd0(src)
    print_counts(s)
    for name, st in s["streams"].items():
        rate = f"{st['rate_hz']:.2f} Hz" if st["rate_hz"] else "-"
        click.echo(f"stream {name}: {st['rows']} rows, {st['duration_s']:.1f} s, {rate} "
                   f"({st['time_source'] or 'derived: the times of the stream it was computed from'}), {st['gaps']} gaps, "
                   f"longest {st['longest_gap_s']:.2f} s")
        if "bottom_lock" in st:
            bl = st["bottom_lock"]
            click.echo(f"  bottom lock {100 * bl['share']:.1f}% of samples, {bl['dropouts']} dropouts, longest {bl['longest_dropout_s']:.1f} s")
        if st.get("dvl_ping_s"):
            click.echo(f"  DVL ping interval {st['dvl_ping_s']:.2f} s (median over the first readings; the lock "
                       "limits are never shorter than a few of it)")
        sig = ", ".join(f"{k} " + ("n/a" if v["valid_share"] is None else f"{100 * v['valid_share']:.0f}%") + (f" ({100 * v['frozen_share']:.0f}% frozen)"
                                                                  if v.get("frozen_share") else "")
                        for k, v in st["signals"].items())
        click.echo(f"  signals (valid share; frozen is not valid): {sig}")

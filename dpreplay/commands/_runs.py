"""How the commands read Runs: the recorded streams only where the derived ones
are recomputed, and a damaged or foreign file as one sentence (exit 1 or 2)."""

from __future__ import annotations

import sys

import click

from dpreplay.io.mcapfile import DamagedFile, NotMcap
from dpreplay.io.mcapio import summary
from dpreplay.replay import DERIVED


def recorded_streams(path: str) -> dict:
    """load_run arguments for the recorded streams only: replay and tune recompute
    the derived ones (estimates, control, ...), so a replayed Run's are not decoded."""
    try:
        s = summary(path)
    except Exception:  # noqa: BLE001 - load reports what is wrong with the file
        return {}
    if s["format_version"] == "1":
        return {}
    return {"streams": [n for n in s["streams"] if n not in DERIVED]}


def load(path, load_run, salvage=False, **kw):
    """``load_run(path, salvage=..., **kw)`` as a command reads a Run: a file that is not
    a Run is a usage error (exit 2), a damaged one exit 1 naming the damage, and
    what ``--salvage`` left out is listed on stderr."""
    try:
        run = load_run(path, salvage=salvage, **kw)
    except NotMcap:
        raise click.UsageError(f"{path} is not a dpreplay Run (not an MCAP file)")
    except DamagedFile as e:
        where = str(e) if str(path) in str(e) else f"{path}: {e}"  # the file named, whichever reader failed
        click.echo(f"dpreplay: {where}; the Run is damaged (--salvage reads what verifies)", err=True)
        sys.exit(1)
    except (ValueError, KeyError) as e:
        raise click.UsageError(f"{path} is not a dpreplay Run ({e})")
    except OSError as e:
        raise click.UsageError(f"{path} cannot be read ({e.strerror})")
    for note in getattr(run, "meta", {}).get("salvaged", []):
        click.echo(f"dpreplay: salvaged {path}: {note}", err=True)
    return run

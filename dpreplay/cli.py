"""The ``dpreplay`` command line: the group that loads each command's module
(``dpreplay/commands/``) when that command runs, the exit status of library
errors (0 ok, 1 unusable data, 2 wrong command line or configuration) and the
one place signal handlers are set."""

from __future__ import annotations

import errno
import importlib
import os
import signal
import sys

import click

from dpreplay import __version__, _cache
from dpreplay.commands._options import CONTEXT, STOP
from dpreplay.errors import DpreplayError
from dpreplay.io.files import is_temporary, remove_pending

#: every command, with the line ``dpreplay --help`` shows for it (a test checks it is the command's own)
COMMANDS = {
    "ingest": "Parse raw logs of one dive into a Run.",
    "info": "Sources, time span, rates, signals, bottom lock and parser statistics of a Run.",
    "replay": "Run the thesis' DP system offline on a Run: estimators, then controller.",
    "simulate": "Simulate a sea-trial scenario and write what the TOGSNAV would have logged.",
    "tune": "Fit what the data can tell and write it as a config fragment.",
    "report": "Test plans and results reports (self-contained HTML, Markdown, JSON).",
    "export": "Write a Run as one table, or as a Rerun recording to scrub through.",
    "layout": "A Foxglove layout for this Run's topics.",
    "whatif": "What other settings would have done on this dive: a counterfactual replay.",
    "capability": "The DP capability polar plot: the largest current held, per direction.",
    "batch": "A fleet's dives on Dask: per dive ingest -> replay -> metrics -> report, then the fleet table and report.",
    "live": "Record a TOGSNAV or PD0 stream as it arrives and replay it when it ends.",
    "play": "Serve a recorded capture over TCP the way the TOGSNAV (or the DVL) would.",
    "upgrade": "Rewrite a Run file of an older format version (1: dpreplay 0.1) as the current one (docs/run-format.md).",
    "formats": "The built-in TOGSNAV string formats and the custom-string identifiers.",
}


def _fail(e: DpreplayError):
    click.echo(f"dpreplay: {e}", err=True)
    sys.exit(e.exit_code)


def _os_error(e: OSError) -> tuple[str, int]:
    """One sentence and an exit status for an operating-system error no command
    caught: a full disk or a device error is 1 (the data could not be written),
    a path the user named that cannot be written is 2 (a wrong command line)."""
    name = e.filename or ""
    if name and is_temporary(os.path.basename(str(name))):  # name the output, not its temporary
        base = os.path.basename(str(name))[1:].rsplit(".dpreplay-", 1)[0]
        name = os.path.join(os.path.dirname(str(name)), base)
    what = f"{name}: " if name else ""
    if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return (f"{what}{e.strerror.lower()}: the output was not written (no partial file is left); "
                "free some space or write elsewhere"), 1
    if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOENT, errno.ENOTDIR, errno.EISDIR,
                   errno.ENAMETOOLONG, errno.EINVAL):
        return f"{what}cannot be written ({(e.strerror or str(e)).lower()}); name another path", 2
    return f"{what}{(e.strerror or str(e)).lower()}", 1


#: commands that end normally on Ctrl-C / SIGTERM (their output written): they poll ``commands._options.STOP``
GRACEFUL = {"live"}


def _on_signal(signum, frame):
    """Ctrl-C (exit 130) or SIGTERM (143): remove the temporary outputs and exit at
    once. An exception would not do: raised inside a compiled callback (numba's
    cache) Python prints and ignores it, and the command would run on."""
    remove_pending()  # imported with the CLI: a signal during a later import finds it whole
    what = "interrupted" if signum == signal.SIGINT else "terminated"
    os.write(2, f"dpreplay: {what}; no partial output was left\n".encode())
    os._exit(128 + signum)


def _on_signal_graceful(_signum, _frame):
    """Ctrl-C / SIGTERM in a ``GRACEFUL`` command: it stops and writes what it has."""
    STOP.set()


COMPILING = {"ingest", "replay", "tune", "simulate", "report", "capability", "whatif", "live", "batch"}  # commands that run compiled kernels


def _command_words(ctx) -> list[str]:
    return list(getattr(ctx, "_protected_args", None) or getattr(ctx, "protected_args", None) or []) + list(ctx.args)


def _compile_notice(ctx) -> None:
    """A line on stderr when the kernels will be compiled (a cold numba cache), at a
    terminal or not: in CI or a script the first command is otherwise silent for minutes."""
    args = _command_words(ctx)
    if args and args[0] in COMPILING and args[:2] != ["report", "plan"] and _cache.cold():
        click.echo("dpreplay: compiling the filters and the controller into numba's cache (first run after an install "
                   "or an upgrade: one to four minutes on two cores; later runs start at once)", err=True)


class _Group(click.Group):
    """The top-level group: a command's module is imported when it runs (or its
    --help is asked for), so ``dpreplay --help`` and a light command do not pay
    for the others' imports (pandas, numba, matplotlib: about a second)."""

    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        return getattr(importlib.import_module(f"dpreplay.commands.{name}"), name)

    def format_commands(self, ctx, formatter):
        with formatter.section("Commands"):
            formatter.write_dl([(name, COMMANDS[name]) for name in sorted(COMMANDS)])

    def invoke(self, ctx):
        _compile_notice(ctx)
        words = _command_words(ctx)
        handler = _on_signal_graceful if words and words[0] in GRACEFUL else _on_signal
        STOP.clear()
        before = {}  # the one place signal handlers are set
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) in (signal.SIG_DFL, signal.default_int_handler):
                before[sig] = signal.signal(sig, handler)
        try:
            return super().invoke(ctx)
        except DpreplayError as e:
            _fail(e)
        except OSError as e:
            msg, code = _os_error(e)
            click.echo(f"dpreplay: {msg}", err=True)
            sys.exit(code)
        finally:  # a program that calls main() as a library gets its own handlers back
            for sig, h in before.items():
                signal.signal(sig, h)


@click.group(cls=_Group, context_settings=CONTEXT)
@click.version_option(__version__, prog_name="dpreplay")
def main():
    """Replay, analyse and tune ROV dynamic-positioning logs.

    \b
    A typical session:
      dpreplay ingest capture.log plc.csv -o dive.mcap --rig rig.toml
      dpreplay info dive.mcap
      dpreplay replay dive.mcap -o dive-replayed.mcap        # estimators, controller
      dpreplay tune dive.mcap --target ekf -o ekf.toml       # fit Q and R
      dpreplay replay dive.mcap -o tuned.mcap --config ekf.toml
      dpreplay report results tuned.mcap -o report.html --json summary.json
      dpreplay export tuned.mcap --rerun dive.rrd

    \b
    Rehearse ashore: dpreplay simulate --list; dpreplay report plan -o plan.html

    A Run (.mcap) opens in Foxglove: one channel per stream (/togsnav, /pd0,
    /plc, /estimates, /control, ...), the vehicle pose on /vehicle/pose after
    replay (its layout: dpreplay layout RUN -o layout.json), the raw source bytes and the
    rejected lines as attachments, parser statistics in the metadata
    (docs/run-format.md).
    """

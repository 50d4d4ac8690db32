"""Options and argument checks that several commands share: their types, the
Run-loading rule (a damaged or foreign file is one sentence, exit 1 or 2), and
--salvage."""

from __future__ import annotations

import os
import threading

import click

from dpreplay.bounds import Bound
from dpreplay.parsers.spec import BUILTIN


#: set by the CLI's signal handler in a command that ends gracefully on Ctrl-C (``cli.GRACEFUL``)
STOP = threading.Event()

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


class Number(click.ParamType):
    """A float option within a ``Bound`` (NaN and infinity refused unless it allows them)."""

    name = "number"

    def __init__(self, bound: Bound):
        self.bound = bound

    def convert(self, value, param, ctx):
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not self.bound.ok(x):
            self.fail(f"{value!r} is not {self.bound.describe()}", param, ctx)
        return x


class Output(click.Path):
    """An output file: its extension says what it holds, the same rule for every
    command (checked before any work, exit status 2); ``-`` for standard output
    where ``stdout`` allows it."""

    def __init__(self, *exts: str, what: str, stdout: bool = False):
        super().__init__(dir_okay=False, allow_dash=stdout)
        self.exts, self.what = tuple(e.lower() for e in exts), what

    def convert(self, value, param, ctx):
        value = super().convert(value, param, ctx)
        if value == "-" and self.allow_dash:
            return value
        if not str(value).lower().endswith(self.exts):
            ends = self.exts[0] if len(self.exts) == 1 else f"{', '.join(self.exts[:-1])} or {self.exts[-1]}"
            self.fail(f"{value}: {self.what} is written as {ends}; name it so", param, ctx)
        return value


RUN_OUT = Output(".mcap", what="a Run")


def json_option(what: str):
    """--json [FILE], the same on every command: alone (or ``-``) the answer as one
    JSON object on standard output instead of the text; with FILE.json the text as
    usual and the JSON written to the file."""
    return click.option("--json", "as_json", is_flag=False, flag_value="-", default=None, metavar="[FILE]",
                        type=Output(".json", what="a JSON answer", stdout=True),
                        help=f"{what.rstrip('.')}: --json alone on standard output instead of the text, "
                             "--json FILE.json into that file as well.")


RATE = Number(Bound(lo=0.0, lo_open=True, hi=10_000.0, unit="Hz"))


LATITUDE = Number(Bound(lo=-90.0, hi=90.0, unit="degrees"))


SEED = click.IntRange(0, 2 ** 32 - 1)


def salvage_option(f):
    """--salvage on a command that reads Runs (its ``salvage`` argument, passed to ``load``)."""
    return click.option("--salvage", is_flag=True,
                        help="Read a damaged Run: keep what verifies (CRCs, sha256), leave out damaged chunks "
                             "and sources, and list what was left out.")(f)


FORMAT_SPEC = click.option("--format-spec", "format_spec", type=click.Path(exists=True, dir_okay=False),
                           help="File with a TOGSNAV custom-string spec, e.g. $X,%hea:f06.2%,...")


def string_format(**kw):
    """--format: one of the built-in TOGSNAV string formats (``parsers.spec.BUILTIN``)."""
    return click.option("--format", "fmt", type=click.Choice(list(BUILTIN)), **kw)


NOMINAL_RATE = click.option("--rate", type=RATE, help="Nominal output rate in Hz for lines without timestamps [10].")


CAUSAL_SET = ("estimators.checks.causal=true",)


CAUSAL = click.option("--causal", is_flag=True,
                      help="Signal checks from the past only (the wild-point level a line through the second "
                           "before): every verdict final at once, so live hands a sample on as it comes (tens of ms "
                           "at 10 Hz); the same as --set estimators.checks.causal=true. The default looks a second "
                           "ahead (a centred median).")


def host_port(text: str, what: str, host_default: str = "") -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        n = int(port)
    except ValueError:
        n = -1
    if not 0 < n < 65536:
        raise click.UsageError(f"{what} {text}: expected HOST:PORT (or :PORT), a port from 1 to 65535")
    return host or host_default, n


def not_an_input(output, *inputs) -> None:
    """Refuse, before any work, an output path that is one of the inputs (also
    through a link or another spelling) or whose folder does not exist."""
    if not output or output == "-":
        return
    folder = os.path.dirname(os.path.abspath(output))
    if not os.path.isdir(folder):
        raise click.UsageError(f"{output}: the folder {folder} does not exist (create it first)")
    if not os.access(folder, os.W_OK):
        raise click.UsageError(f"{output}: the folder {folder} is not writable")
    for i in inputs:
        if not i:
            continue
        same = os.path.realpath(output) == os.path.realpath(i)
        if not same and os.path.exists(output) and os.path.exists(i):
            same = os.path.samefile(output, i)
        if same:
            raise click.UsageError(f"-o {output} is the input {i}: dpreplay never overwrites an input; name a new file")

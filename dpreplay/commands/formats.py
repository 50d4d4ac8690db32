"""``dpreplay formats``."""

from __future__ import annotations

import click

from dpreplay.commands._options import CONTEXT
from dpreplay.parsers.spec import BUILTIN, builtin_spec, IDENTIFIERS, OPERATORS


@click.command(context_settings=CONTEXT)
def formats():
    """The built-in TOGSNAV string formats and the custom-string identifiers."""
    for name in BUILTIN:
        s = builtin_spec(name)
        click.echo(f"{name}: {s.n_fields} fields\n  {s.text}")
    click.echo("\nidentifiers (app. F Table 10) -> dpreplay signal:")
    for code, i in IDENTIFIERS.items():
        click.echo(f"  {code}  {i.description} [{i.native_unit}] -> {i.signal}")
    click.echo("operators (Table 11): " + "; ".join(f"{k} {v}" for k, v in OPERATORS.items()))

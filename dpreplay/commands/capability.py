"""``dpreplay capability``."""

from __future__ import annotations

import click
import numpy as np

from dpreplay.commands._options import CONTEXT, json_option, not_an_input, Output
from dpreplay.commands._output import emit_json
from dpreplay.config import replay_settings
from dpreplay.control.allocation import failed_out
from dpreplay.control.capability import capability as cap
from dpreplay.control.params import ControlConfig
from dpreplay.report.figures import capability_polar, save


@click.command(context_settings=CONTEXT)
@click.option("-o", "--output", type=Output(".png", ".svg", ".pdf", what="the polar plot"), help="Polar plot to write (.png, .svg, .pdf).")
@click.option("--failed", multiple=True, type=click.IntRange(1, 64), help="A failed thruster (1-based, in the vehicle file's order: Merlin 1-8); repeat for several. The plot shows intact and failed.")
@click.option("--directions", type=click.IntRange(8, 3600), default=360, show_default=True, help="Number of directions.")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Vehicle/config TOML (damping, thrusters).")
@click.option("--set", "sets", multiple=True, help="Override a value, e.g. --set vehicle.thrusters.tau_max=1500.")
@json_option("Print the limits per direction as JSON.")
def capability(output, failed, directions, configs, sets, as_json):
    """The DP capability polar plot: the largest current held, per direction.

    Thesis 3.5 and app. E: from the thruster limit, T (3.31), the allocation and
    the tow-tank damping.

    \b
    Example:
      dpreplay capability -o capability.png --failed 5
    """
    not_an_input(output, *configs)

    _, model = replay_settings(configs, sets)
    cases = {"all thrusters": cap(model, directions)}
    if failed:
        avail = failed_out(ControlConfig(), model, failed)
        cases[f"thruster {', '.join(map(str, failed))} failed"] = cap(model, directions, avail)
    if output:
        save(capability_polar(cases, f"DP capability, {model.name}"), output)
    if emit_json(as_json, {k: v.as_dict() for k, v in cases.items()}):
        return
    for k, v in cases.items():
        i = int(np.argmin(v.v_max))
        click.echo(f"{k}: {v.v_max.min():.2f} m/s at {np.degrees(v.beta[i]):.0f} deg (worst) to {v.v_max.max():.2f} m/s")
    if output:
        click.echo(f"wrote {output}")

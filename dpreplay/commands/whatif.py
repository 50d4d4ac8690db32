"""``dpreplay whatif``."""

from __future__ import annotations

import os
import sys

import click

from dpreplay.commands._options import CONTEXT, json_option, not_an_input, Output, RUN_OUT, salvage_option, SEED
from dpreplay.commands._output import emit_json
from dpreplay.commands._runs import load
from dpreplay.config import layered
from dpreplay.io.files import atomic_output
from dpreplay.io.mcapio import load_run, save_run
from dpreplay.progress import Progress
from dpreplay.provenance import applied, generated, of_run, of_settings
from dpreplay.report.whatif import consistency_text, criteria_rows, whatif_html
from dpreplay.whatif import whatif as do_whatif


@click.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=RUN_OUT, help="The counterfactual dive as a Run (.mcap): every report, export and viewer reads it.")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="The candidate: a config or fragment ([control] gains, reference model, allocation weights, [estimators], [vehicle]); on top of the dive's own settings, later ones win.")
@click.option("--set", "sets", multiple=True, help="One candidate value: --set control.lambda_eta='[0.4,0.4,0.3,1,1,0.6]'.")
@click.option("--plant", "plants", multiple=True, type=click.Path(exists=True, dir_okay=False), help="The vehicle as identified (tune --target damping / thruster fragments): the simulated vehicle of both the dive's own settings and the candidate.")
@click.option("--failed", multiple=True, type=click.IntRange(1, 64), help="A failed thruster of the candidate (1-based, as the PLC numbers them); repeat for several.")
@click.option("--draws", type=click.IntRange(1, 1000), default=1, show_default=True, help="Noise draws per simulation: the figures are the median, with the range.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the noise draws.")
@click.option("--report", "report_path", type=Output(".html", what="a report"), help="Write the comparison report (self-contained HTML).")
@json_option("Print the comparison as JSON.")
@salvage_option
def whatif(run, output, configs, sets, plants, failed, draws, seed, report_path, as_json, salvage):
    """What other settings would have done on this dive: a counterfactual replay.

    RUN is a replayed dive with its PLC trace (commanded force, pilot inputs,
    modes). From it: the disturbance the vehicle fought (the smoothed bias
    forces b_X, b_Y, b_Z and the current of the two EKFs, turned into plant
    forces; the moments from the measured rates), the pilot inputs and
    the mode sequence, where the DVL had bottom lock, and sensor noise of the
    size the dive's own data show. The closed loop (the controller, allocation
    and estimator code of replay and simulate) flies the plant twice: with the
    dive's own settings, the check that plant and forcing explain the dive, and
    with the candidate (--config, --set, --failed).

    \b
    Example:
      dpreplay whatif dive-replayed.mcap --set control.lambda_eta='[0.4,0.4,0.3,1,1,0.6]' \\
          --plant damping.toml --draws 5 -o whatif.mcap --report whatif.html

    The comparison gives footprint r50/r95/max, heading and depth error,
    saturation share and thrust used for the dive as flown, own settings and
    candidate. Exit status 1 when own settings do not reproduce the dive
    (consistency fail): the candidate's figures are then not to be trusted.
    """
    not_an_input(output, run, *configs, *plants)
    not_an_input(report_path, run, *configs, *plants)
    if report_path and os.path.realpath(report_path) == os.path.realpath(output):
        raise click.UsageError("--report and -o name the same file")

    layers, where = layered(configs, sets)
    vehicle, _ = layered(plants)
    extra = set(vehicle) - {"vehicle"}
    if extra:
        raise click.UsageError(f"--plant takes vehicle fragments ([vehicle]); {', '.join(plants)} also has "
                               f"{', '.join(sorted(extra))}: give those with --config")
    r = load(run, load_run, salvage=salvage)
    with Progress("flying the dive again (simulations)", 2 * draws, quiet=as_json == "-") as bar:
        w = do_whatif(r, layers, where, vehicle, tuple(failed), draws, seed, lambda case: bar.update(1, case))
    save_run(w.run, output)

    trace = dict(generated() + of_run(r) + of_settings(applied(configs, sets), "candidate")
                 + (of_settings(applied(plants), "plant") if plants else []))
    if report_path:
        with atomic_output(report_path) as fh:
            fh.write(whatif_html(w.summary, r, w.own_run, w.run, w.forcing.table, f"What if: {run}",
                                 trace.items()).encode())
    con = w.summary["consistency"]
    if not emit_json(as_json, {"output": output, "report": report_path, **w.summary, "trace": trace}):
        click.echo(f"wrote {output}" + (f" and {report_path}" if report_path else ""))
        click.echo(f"own settings against the dive: {con['level']}  (" + ", ".join(
            f"{k} {consistency_text(v)}" for k, v in con.items() if isinstance(v, dict)) +
            "; pass within 10% (shares within 0.05), warn within 25% (0.15))")
        rows = [("criterion", "as flown", "own", "candidate", "change")]
        rows += [(name, a, o, c, ch) for name, _, a, o, c, ch in criteria_rows(w.summary)]
        wide = [max(len(str(r[i])) for r in rows) for i in range(5)]  # every column as wide as its widest cell
        for r in rows:
            click.echo("  " + f"{r[0]:<{wide[0]}s}  " + "  ".join(f"{str(x):>{wide[i + 1]}s}" for i, x in enumerate(r[1:4]))
                       + f"  {r[4]}")
    if con["level"] == "fail":
        click.echo("dpreplay: the dive's own settings do not reproduce the dive: plant or forcing is off, "
                   "the candidate's figures are not to be trusted (see the report)", err=True)
        sys.exit(1)

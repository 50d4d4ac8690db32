"""``dpreplay tune``."""

from __future__ import annotations

import os
import sys

import click
import pandas as pd

from dpreplay.commands._options import CONTEXT, json_option, not_an_input, Output, salvage_option, SEED
from dpreplay.commands._output import emit_json, print_fit
from dpreplay.commands._runs import load, recorded_streams
from dpreplay.config import control_settings, replay_settings, to_toml
from dpreplay.fleet import dask_client
from dpreplay.io.files import atomic_output
from dpreplay.io.mcapio import load_run, summary
from dpreplay.progress import Progress
from dpreplay.provenance import applied, generated, of_files, of_settings
from dpreplay.report.fit import fit_report
from dpreplay.tune import fragment_header, MAX_EVALUATIONS
from dpreplay.tune.run import tune as do_tune


def _read_csv(path):
    try:
        return pd.read_csv(path, comment="#")
    except Exception as e:  # noqa: BLE001 - any parse error is the user's file
        raise click.UsageError(f"{path}: not a readable CSV table ({e})")


@click.command(context_settings=CONTEXT)
@click.argument("inputs", nargs=-1, type=click.Path(exists=True, dir_okay=False))
@click.option("--target", required=True, type=click.Choice(["ekf", "damping", "thruster", "controller"]), help="What to fit.")
@click.option("-o", "--output", required=True, type=Output(".toml", what="a config fragment"), help="Config fragment to write (.toml); replay --config takes it.")
@click.option("--truth", "truths", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Ground truth CSV (from simulate), one per Run, in order: fit to the truth instead of the likelihood.")
@click.option("--holdout", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Runs only scored, not fitted (cross-validation).")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Config/fragments to start from (e.g. the identified damping for --target controller).")
@click.option("--set", "sets", multiple=True, help="Override a starting value.")
@click.option("--variant", type=click.Choice(["corrected", "as-flown"]), help="Model variant of the filters being tuned.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the simulations (--target controller).")
@click.option("--max-evaluations", "max_evaluations", type=click.IntRange(4, 10000), default=MAX_EVALUATIONS,
              show_default=True,
              help="Closed-loop evaluations the controller search may use (about 0.3 s each).")
@click.option("--report", "report_path", type=Output(".html", what="a fit report"), help="Write a fit report (self-contained HTML).")
@click.option("--scheduler", help="--target damping on many Runs: spread the per-Run work over Dask (local: a "
                                  "LocalCluster on this machine; tcp://HOST:8786: a running scheduler whose workers "
                                  "read the Run files themselves). Default: in this process.")
@click.option("--workers", type=click.IntRange(1, 512), help="Worker processes of --scheduler local [one per core].")
@json_option("Print the fit summary as JSON.")
@salvage_option
def tune(inputs, target, output, truths, holdout, configs, sets, variant, seed, max_evaluations, report_path, scheduler,
         workers, as_json, salvage):
    """Fit what the data can tell and write it as a config fragment.

    \b
      ekf         Q and R of both EKFs from Runs: maximum likelihood of the
                  innovations (or, with --truth, least estimation error);
                  per value an uncertainty, and a warning when the data
                  cannot tell it (flat objective)
      damping     quadratic damping from a tow-tank table (CSV, as
                  datasets/thesis/tow-tank-drag.csv) or from Runs (eq. 3.14
                  with M known; also the thrust gain of the thruster map)
      thruster    frequency-thrust map from a pull-test table (CSV), compared
                  with the thesis' sine map on the same points
      controller  Lambda gains by closed-loop simulation of ch. 8 scenarios,
                  or, given replayed Runs, on the dives' own recovered
                  disturbance, pilot inputs and modes (as dpreplay whatif)

    \b
    Example:
      dpreplay tune datasets/thesis/tow-tank-drag.csv --target damping -o damping.toml
      dpreplay tune dive.mcap --target ekf -o ekf.toml --report ekf-fit.html
      dpreplay replay dive.mcap -o tuned.mcap --config ekf.toml

    A fit that does not converge says so and exits with status 1.
    """
    not_an_input(output, *inputs, *truths, *holdout, *configs)
    not_an_input(report_path, *inputs, *truths, *holdout, *configs)

    cfg, model = replay_settings(configs, sets, variant)
    ctrl = control_settings(configs, sets, variant)
    mcaps = [p for p in inputs if p.lower().endswith(".mcap")]
    if scheduler:  # the workers read the Runs; here only their metadata is checked

        for p in mcaps:
            try:
                summary(p)
            except Exception as e:  # noqa: BLE001 - the same message a full load would give
                raise click.UsageError(f"{p} is not a dpreplay Run ({e})")
        runs = mcaps
    else:
        runs = [load(p, load_run, salvage=salvage, raw=False, **recorded_streams(p)) for p in mcaps]
    tables = [_read_csv(p) for p in inputs if p.lower().endswith(".csv")]
    other = [p for p in inputs if not p.lower().endswith((".mcap", ".csv"))]
    if other:
        raise click.UsageError(f"inputs must be Runs (.mcap) or tables (.csv): {', '.join(other)}")
    if truths and len(truths) != len(runs):
        raise click.UsageError(f"give one --truth per Run ({len(runs)} Runs, {len(truths)} truths)")
    tr = [_read_csv(p) for p in truths] if truths else None
    hold = [load(p, load_run, salvage=salvage, raw=False, **recorded_streams(p)) for p in holdout]
    done = {}
    bar = Progress(f"fitting {target} (evaluations)", quiet=as_json == "-")

    def progress(what):  # the optimisers give no length: a line that counts the evaluations as they happen
        done[what] = done.get(what, 0) + 1
        bar.update(1, ", ".join(f"{k} {v}" for k, v in done.items()))

    if scheduler:
        if target != "damping" or not runs:
            raise click.UsageError("--scheduler spreads a joint damping fit over Runs (--target damping with .mcap inputs)")

        with dask_client(scheduler, workers) as client:  # the workers read the Run files
            res = do_tune(target, [os.path.abspath(p) for p in runs], tables, cfg, ctrl, model, tr, hold, seed,
                          max_evaluations, progress, client)
    else:
        res = do_tune(target, runs, tables, cfg, ctrl, model, tr, hold, seed, max_evaluations, progress)
    bar.close()

    header = fragment_header(res, f"dpreplay tune --target {target}\ninputs: {', '.join(inputs) or '(simulation)'}")
    with atomic_output(output) as fh:
        fh.write(to_toml(res.fragment, header).encode())

    trace = dict(generated() + of_files(list(inputs)) + of_settings(applied(configs, sets)))
    if report_path:
        with atomic_output(report_path) as fh:
            fh.write(fit_report(res, list(inputs), trace.items()).encode())
    if not emit_json(as_json, {"target": target, "output": output, "converged": res.converged,
                           "warnings": res.warnings, "fragment": res.fragment, "summary": res.summary, "trace": trace}):
        click.echo(f"wrote {output}" + (f" and {report_path}" if report_path else ""))
        print_fit(res)
    if not res.converged:
        click.echo(f"dpreplay: the {target} fit did not converge; the fragment is the best point found", err=True)
        sys.exit(1)

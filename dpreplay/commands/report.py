"""``dpreplay report``."""

from __future__ import annotations

import os

import click
import pandas as pd

from dpreplay.commands._options import CONTEXT, json_option, not_an_input, Output, salvage_option
from dpreplay.commands._output import emit_json, printable, write_document
from dpreplay.commands._runs import load
from dpreplay.config import control_settings, load_toml, replay_settings
from dpreplay.io.mcapio import load_run
from dpreplay.progress import Progress
from dpreplay.provenance import applied, generated, of_files
from dpreplay.report.plan import default_plan, plan_from_dict, plan_html, plan_markdown
from dpreplay.report.results import ResultsJob


@click.group(context_settings=CONTEXT)
def report():
    """Test plans and results reports (self-contained HTML, Markdown, JSON)."""


@report.command("plan", context_settings=CONTEXT)
@click.argument("plan_file", required=False, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=Output(".html", ".md", ".pdf", what="a plan"), help="PLAN.html, PLAN.md for Markdown, or PLAN.pdf (printed by headless Chromium).")
def report_plan(plan_file, output):
    """The test plan as the document a team takes to sea: ordered tests, a
    checklist per procedure, what to log (signal names), acceptance criteria,
    space for notes. Without PLAN_FILE: the ch. 8 programme of the thesis."""
    not_an_input(output, *([plan_file] if plan_file else []))
    printable(output)

    plan = _plan(plan_file)
    trace = generated() + (of_files([plan_file], "plan file") if plan_file else [("plan file", "the built-in ch. 8 plan")])
    text = plan_markdown(plan, trace) if output.lower().endswith(".md") else plan_html(plan, trace)
    write_document(output, text)
    click.echo(f"wrote {output} ({len(plan.tests)} tests)")


def _plan(path):
    return default_plan() if path is None else plan_from_dict(load_toml(path), path)


@report.command("results", context_settings=CONTEXT)
@click.argument("runs", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=Output(".html", ".pdf", what="a report"), help="REPORT.html to write, or REPORT.pdf (printed by headless Chromium).")
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), help="Plan TOML (default: the ch. 8 plan).")
@click.option("--test", "test_id", help="Which plan test the Runs are (default: from each Run's metadata).")
@click.option("--compare", "compare_cfg", type=click.Path(exists=True, dir_okay=False), help="A config fragment: replay each Run with it too and plot both.")
@click.option("--truth", "truths", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Truth CSV per Run (simulations): drawn in the North-East plot.")
@json_option("The summary of every metric")
@salvage_option
def report_results(runs, output, plan_file, test_id, compare_cfg, truths, as_json, salvage):
    """Results of Runs against a test plan: per test the metrics with pass /
    warn / fail, the generic station-keeping and estimator metrics, figures
    (North-East with the 0.2 m circle, estimates with +-2 sigma, innovations
    and NIS, DVL and mode timelines, forces and thrusters, DP capability) and
    the overall verdict. Runs that have not been replayed are replayed first
    (corrected variant). Exit status 0 whatever the verdict; read --json."""
    not_an_input(output, *runs, plan_file, compare_cfg, *truths)
    not_an_input(as_json, *runs, plan_file, compare_cfg, *truths)
    printable(output)

    plan = _plan(plan_file)
    if test_id and plan.find(test_id) is None:
        raise click.UsageError(f"--test {test_id}: not in the plan ({', '.join(t.id for t in plan.tests)})")
    compare = ((os.path.basename(compare_cfg), *replay_settings([compare_cfg]), control_settings([compare_cfg]),
                applied([compare_cfg])) if compare_cfg else None)
    job = ResultsJob([lambda p=p: load(p, load_run, salvage=salvage, raw=False) for p in runs], [os.path.basename(p) for p in runs],
                     plan, test_id, (*replay_settings(), control_settings()), compare,
                     [pd.read_csv(t) for t in truths] if truths else None, applied())
    with Progress("report (stages)", len(job.stages), quiet=as_json == "-") as bar:
        for label, step in job.stages:
            bar.update(0, label)
            step()
            bar.update(1)
    summ, html = job.summary, job.html
    write_document(output, html)
    if not emit_json(as_json, summ, sort_keys=True):
        click.echo(f"wrote {output}: overall {summ['overall']}")
        for r in summ["runs"]:
            click.echo(f"  {r['file']}: {r['test'] or 'no test'} -> {r['verdict']}")

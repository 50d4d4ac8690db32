"""``dpreplay replay``."""

from __future__ import annotations

import json

import click

from dpreplay.commands._options import CAUSAL, CAUSAL_SET, CONTEXT, json_option, not_an_input, RUN_OUT, salvage_option
from dpreplay.commands._output import emit_json, model_line, print_diagnostics
from dpreplay.commands._runs import load, recorded_streams
from dpreplay.config import replay_settings, run_settings
from dpreplay.io.mcapio import load_run, save_run
from dpreplay.progress import Progress
from dpreplay.provenance import applied
from dpreplay.replay import recorded_settings, replay as do_replay
from dpreplay.text import bt_noise


@click.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=RUN_OUT, help="Run file to write (.mcap).")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Config TOML or tune fragment ([estimators], [vehicle]); several are applied in order.")
@click.option("--set", "sets", multiple=True, help="Override one value: --set estimators.lock.uptime_s=10, --set estimators.horizontal.r='[1e-4,1e-4,4e-4,4e-4]'.")
@click.option("--variant", type=click.Choice(["corrected", "as-flown"]), help="corrected (default): the consistent model; as-flown: the sea-trial configuration of thesis 6.1.")
@click.option("--smooth", is_flag=True, help="Add an RTS smoother pass (stream 'smoothed'): the best offline estimate.")
@CAUSAL
@click.option("--control", "control_mode", type=click.Choice(["auto", "hold", "off"]), default="auto", show_default=True,
              help="auto: run the controller where the Run says what the pilot did (a PLC trace with the mode or "
                   "pilot inputs, or a rig with dp_vehicle = true); hold: always, holding station where the log "
                   "starts (a counterfactual without DP information); off: estimators only.")
@click.option("--no-control", is_flag=True, help="Same as --control off.")
@json_option("Print the diagnostics as JSON.")
@salvage_option
def replay(run, output, configs, sets, variant, smooth, causal, control_mode, no_control, as_json, salvage):
    """Run the thesis' DP system offline on a Run: estimators, then controller.

    Signal checks (wild points, frozen and stuttering signals), the DVL lock
    logic (Figure 5.3), the horizontal EKF (N, E, surge, sway, current, bias) and
    the vertical EKF (depth, depth rate, altitude, bias). The output Run gets the
    streams checks, dvl_lock, estimates (with standard deviations), innovations
    (with NIS) and, with --smooth, smoothed; replaying again replaces them.

    Then the controller and the thrust allocation (stream control: tau, thrust
    and frequency per thruster, saturation, allocation residual, setpoints,
    mode), driven by the pilot inputs and mode the Run's PLC trace carries. A
    Run without them (a DVL file alone) gets no controller unless --control
    hold asks for one: it then holds station where the log starts (mode from
    --set control.mode=..., default dp) and the Run and its report say that this
    is a counterfactual, not what the vehicle did.

    The diagnostics give per sensor the share of NIS outside the chi-square 95%
    bound, the innovation whiteness, gaps and dead-reckoning time, each with
    pass / warn / fail.
    """
    not_an_input(output, run, *configs)
    sets = sets + CAUSAL_SET if causal else sets

    cfg, model = replay_settings(configs, sets, variant)  # a wrong setting is refused before the Run is read
    control_mode = "off" if no_control else control_mode
    bar = Progress("replay (stages)", 3, quiet=as_json == "-")
    bar.update(0, "reading the Run")
    r = load(run, load_run, salvage=salvage, raw="packed", **recorded_streams(run))  # the sources carried through
    bar.update(1, "estimators" + (", smoother" if smooth else "") + (", controller" if control_mode != "off" else ""))
    recorded = recorded_settings(r)
    cfg, model, ctrl = run_settings(recorded, configs, sets, variant)
    if control_mode == "off":
        ctrl = None
    if recorded and as_json != "-":
        click.echo(f"settings: the simulation's, recorded in the Run ({json.dumps(recorded)}), then --config and --set",
                   err=True)
    out = do_replay(r, cfg, model, smooth=smooth, control=ctrl, control_mode=control_mode,
                    applied=applied(configs, sets, recorded))
    bar.update(1, f"writing {output}")
    save_run(out, output)
    bar.update(1, "done")
    bar.close()
    d = out.meta["replay"].get("diagnostics", {})
    if emit_json(as_json, {"output": output, "variant": cfg.variant, "diagnostics": d,
                       "control": out.meta["replay"].get("control")}):
        return
    click.echo(f"wrote {output} ({cfg.variant}{', smoothed' if smooth else ''})")
    click.echo("  " + model_line(d))
    if bt_noise(d):
        click.echo("  bottom-track noise " + bt_noise(d))
    print_diagnostics(d)
    c = out.meta["replay"].get("control")
    if c:
        modes = ", ".join(f"{k} {100 * v:.0f}%" for k, v in c["mode_share"].items() if v > 0)
        click.echo(f"  control      modes: {modes}; thrusters saturated {100 * c['saturated_share']:.1f}% of samples")

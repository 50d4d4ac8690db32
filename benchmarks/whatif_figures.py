"""The figures of docs/whatif.md's table and the README's what-if paragraph, as
``tests/test_whatif.py`` computes them (seed 3, a 200 s station-keeping dive):
the own-settings check, softer gains predicted against the same dive simulated
with them, and a failed thruster in a strong current.

    python3 benchmarks/whatif_figures.py
"""

from __future__ import annotations

import tempfile
from dataclasses import replace

SEED = 3
GAINS_B = [0.15, 0.15, 0.15, 1.0, 1.0, 0.3]  # the test's softer gains


def dive(tmp: str, trial, ctrl=None, sets=(), name="dive"):
    """A simulated dive (closed loop with ``ctrl``), ingested from its files and replayed."""
    from dpreplay.config import control_settings, replay_settings
    from dpreplay.replay import replay
    from dpreplay.sim.io import trial_run

    est, model = replay_settings(sets=sets)
    ctrl = ctrl or control_settings()
    return replay(trial_run(trial, tmp, model, est, ctrl, SEED, name=name), est, model, control=ctrl)


def main() -> None:
    from dpreplay.config import control_settings
    from dpreplay.sim.trials import TRIALS
    from dpreplay.whatif import criteria, whatif

    tmp = tempfile.mkdtemp()
    sk = replace(TRIALS["station_keeping_seabed"], duration_s=200.0)
    a = dive(tmp, sk, name="a")
    c = whatif(a, {"control": {"lambda_eta": list(control_settings().lambda_eta)}}, "gains A", draws=3, seed=1).summary
    k = c["criteria"]
    print(f"own settings: r95 {100 * k['sk_r95_m']['own']['median']:.2f} cm against the dive's "
          f"{100 * k['sk_r95_m']['flown']:.2f} cm; heading RMS {k['heading_error_rms_deg']['own']['median']:.3f} deg "
          f"against {k['heading_error_rms_deg']['flown']:.3f} deg; consistency {c['consistency']['level']}")
    b_true = criteria(dive(tmp, sk, replace(control_settings(), lambda_eta=tuple(GAINS_B)), name="b"))
    k = whatif(a, {"control": {"lambda_eta": GAINS_B}}, "gains B", draws=3, seed=1).summary["criteria"]
    print(f"gains B: r95 {100 * k['sk_r95_m']['candidate']['median']:.1f} cm predicted, "
          f"{100 * b_true['sk_r95_m']:.1f} cm true; heading RMS {k['heading_error_rms_deg']['candidate']['median']:.3f} "
          f"deg predicted, {b_true['heading_error_rms_deg']:.3f} deg true")
    hard = replace(sk, current_speed=0.78)
    sets = ("vehicle.thrusters.tau_max=400",)
    a2 = dive(tmp, hard, sets=sets, name="hard")
    failed = replace(control_settings(), available=(True,) * 4 + (False,) + (True,) * 3)
    truth = criteria(dive(tmp, hard, failed, sets=sets, name="failed"))
    k = whatif(a2, {}, "thruster 5 failed", vehicle={"vehicle": {"thrusters": {"tau_max": 400.0}}}, failed=(5,),
               draws=2, seed=1).summary["criteria"]
    print(f"thruster 5 failed: saturation {100 * k['saturation_share']['candidate']['median']:.0f} % predicted, "
          f"{100 * truth['saturation_share']:.0f} % true (intact {100 * k['saturation_share']['own']['median']:.1f} %); "
          f"r95 {k['sk_r95_m']['candidate']['median']:.2f} m predicted, {truth['sk_r95_m']:.2f} m true "
          f"(intact {100 * k['sk_r95_m']['own']['median']:.1f} cm)")


if __name__ == "__main__":
    main()

"""The RTS smoother's backward recursion (``kalman.rts_pass``) on a stored filter
run of a generated log, against the same recursion with the gain taken by an SVD
pseudo-inverse per sample (what ``rts_pass`` did before ``smoother_gain``), in the
same process; and how far apart their smoothed states are.

    python3 benchmarks/bench_smoother.py [--hours 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_estimators import make_inputs  # noqa: E402


def pinv_pass():
    """The recursion with C = Pf Phi^T pinv(Pp), compiled as ``rts_pass`` is."""
    from dpreplay._jit import njit

    @njit(nogil=True, cache=False)
    def rts_pinv(xf, Pf, xp, Pp, Phi, xs_end, Ps_end):
        n, d = xf.shape
        xs = np.empty((n, d))
        sd = np.empty((n, d))
        Ps = Ps_end.copy()
        xs[n - 1] = xs_end
        for i in range(d):
            sd[n - 1, i] = np.sqrt(max(Ps[i, i], 0.0))
        for k in range(n - 2, -1, -1):
            C = Pf[k] @ Phi[k + 1].T @ np.linalg.pinv(Pp[k + 1])
            xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])
            Ps = Pf[k] + C @ (Ps - Pp[k + 1]) @ C.T
            for i in range(d):
                sd[k, i] = np.sqrt(max(Ps[i, i], 0.0))
        return xs, sd, Ps

    return rts_pinv


def best_of(fn, args, repeat: int = 3) -> tuple[float, tuple]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=2.0, help="length of the generated 10 Hz log")
    a = ap.parse_args()

    from dpreplay.config import replay_settings
    from dpreplay.estimators.kalman import rts_pass
    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.estimators.stack import prepare, run_filter, smoother_args

    n = int(a.hours * 36000)
    fi = prepare(make_inputs(n), EstimatorConfig(), replay_settings()[1])
    print(f"{n} samples ({a.hours:g} h at 10 Hz)")
    baseline = pinv_pass()
    for args in (fi.horizontal, fi.vertical):
        out, _ = run_filter(smoother_args(args, run_filter(args)[0]), store=True)
        k = (out.x, out.Pf, out.xp, out.Pp, out.Phi, out.x[-1].copy(), out.Pf[-1].copy())
        small = tuple(v[:10] for v in k[:5]) + (k[0][9].copy(), k[1][9].copy())
        rts_pass(*small)  # compiled before timing
        baseline(*small)
        t_new, (xs, sd, _) = best_of(rts_pass, k)
        t_old, (xs0, sd0, _) = best_of(baseline, k)
        scale = np.maximum(np.abs(xs0).max(axis=0), 1e-12)
        print(f"{args.decl:10s}: Cholesky gain {t_new / n * 1e6:.2f} us/sample, pinv {t_old / n * 1e6:.2f} "
              f"us/sample: {t_new / t_old:.2f}x; largest difference {np.abs(xs - xs0).max(axis=0).max():.2e} "
              f"(relative to each state's range {(np.abs(xs - xs0).max(axis=0) / scale).max():.1e}), "
              f"in sigma {np.abs(sd - sd0).max():.2e}")


if __name__ == "__main__":
    main()

"""Figures. Each function takes results and returns a matplotlib Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def capability_polar(caps: dict, title: str = "DP capability"):
    """Polar plot of the largest current that can be held, one curve per case
    (name -> Capability); 0 deg = surge+, 90 deg = sway+ (clockwise, as a compass)."""
    fig = plt.figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    for name, c in caps.items():
        b = np.append(c.beta, c.beta[0])
        v = np.append(c.v_max, c.v_max[0])
        ax.plot(b, v, label=f"{name} (min {c.v_max.min():.2f} m/s)")
    ax.set_title(f"{title}\nlargest current held [m/s]", fontsize=10)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.18), fontsize=8)
    fig.tight_layout()
    return fig


def save(fig, path: str) -> None:
    """Write a figure atomically (format from the extension)."""
    import os

    from dpreplay.io.mcapio import atomic_output

    ext = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    with atomic_output(path) as fh:
        fig.savefig(fh, format=ext, dpi=110)
    plt.close(fig)

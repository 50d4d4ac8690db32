import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "datasets")
REAL_DVL = os.path.join(DATA, "real-dvl")
FIG41 = os.path.join(DATA, "thesis", "figure-4.1.txt")


@pytest.fixture
def fig41_bytes():
    with open(FIG41, "rb") as fh:
        return fh.read()


def read(path):
    with open(path, "rb") as fh:
        return fh.read()


_SIM_CACHE = {}


def simulated(tmp_path_factory, scenario: str, seed: int = 0, duration=None):
    """(Run, truth) of a simulated scenario, ingested from the files the simulator
    wrote (so the parsers are in the loop). Cached per session."""
    key = (scenario, seed, duration)
    if key not in _SIM_CACHE:
        import pandas as pd

        from dpreplay.io.mcapio import load_run
        from dpreplay.sim.io import write_simulation
        from dpreplay.sim.scenarios import SCENARIOS

        d = tmp_path_factory.mktemp(f"sim-{scenario}-{seed}")
        paths = write_simulation(SCENARIOS[scenario], str(d / f"{scenario}.log"), seed=seed, duration_s=duration,
                                 rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1", run_out=str(d / "run.mcap"))
        _SIM_CACHE[key] = (load_run(paths["run"]), pd.read_csv(paths["truth"]), paths)
    return _SIM_CACHE[key]

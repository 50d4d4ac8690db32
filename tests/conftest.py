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

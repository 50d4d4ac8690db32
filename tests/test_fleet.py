"""dpreplay batch: a fleet's dives on a Dask LocalCluster with two worker processes;
each dive's outputs are those of ingest + replay on it alone; a broken dive is
reported and the others go on; a second batch skips what is up to date."""

import os

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from dpreplay.cli import main
from dpreplay.errors import ConfigError
from dpreplay.fleet import read_manifest
from dpreplay.report.fleet import fleet_trends, trend
from dpreplay.sim.io import write_fleet


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    return write_fleet(4, str(d / "in"), seed=1, duration_s=30.0), d


def test_batch_on_a_local_cluster_equals_each_dive_alone_and_isolates_the_broken_one(fleet):
    manifest, d = fleet
    out = d / "out"
    r = CliRunner().invoke(main, ["batch", manifest, "-o", str(out), "--workers", "2"])
    assert r.exit_code == 1, r.output  # one dive is broken
    df = pd.read_parquet(out / "fleet.parquet")
    assert df["status"].tolist() == ["done", "done", "done", "failed"]
    bad = df.iloc[3]
    assert bad["stage"] == "ingest" and "no navigation stream" in bad["error"]
    assert "failed dive-004 at ingest" in r.output
    # every good dive: the bytes ingest + replay write when run on it alone
    for dive in read_manifest(manifest)[:3]:
        alone = d / f"{dive.id}.mcap"
        assert CliRunner().invoke(main, ["ingest", *dive.files, "--rig", dive.rig, "-o", str(alone)]).exit_code == 0
        assert CliRunner().invoke(main, ["replay", str(alone), "-o", str(d / f"{dive.id}-r.mcap")]).exit_code == 0
        assert (out / dive.id / "run.mcap").read_bytes() == (d / f"{dive.id}-r.mcap").read_bytes()
        assert (out / dive.id / "report.html").stat().st_size > 10_000
    assert df.loc[0, "verdict"] in ("pass", "warn", "fail") and df.loc[0, "test"] == "station_keeping_seabed"
    html = (out / "fleet.html").read_text()
    assert 'href="dive-001/report.html"' in html and "dive-004" in html
    # a second batch: everything up to date is skipped; --force redoes it
    r = CliRunner().invoke(main, ["batch", manifest, "-o", str(out), "--workers", "2", "--json"])
    s = __import__("json").loads(r.stdout)
    assert (s["skipped"], s["done"], s["failed"]) == (3, 0, 1)
    r = CliRunner().invoke(main, ["batch", manifest, "-o", str(out), "--workers", "2", "--force", "--json"])
    s = __import__("json").loads(r.stdout)
    assert (s["skipped"], s["done"], s["failed"]) == (0, 3, 1)


def test_manifests_toml_csv_and_folders(fleet, tmp_path):
    manifest, d = fleet
    dives = read_manifest(manifest)
    assert [x.id for x in dives] == ["dive-001", "dive-002", "dive-003", "dive-004"]
    assert dives[1].vehicle == "rov-b" and dives[1].date == "2026-01-12" and all(os.path.isabs(f) for f in dives[0].files)
    csv = tmp_path / "m.csv"
    csv.write_text("id,files,rig,date\n" + "".join(f"{x.id},{';'.join(x.files)},{x.rig},{x.date}\n" for x in dives))
    assert [x.files for x in read_manifest(str(csv))] == [x.files for x in dives]
    folder = read_manifest(os.path.dirname(manifest))
    assert [x.id for x in folder] == [x.id for x in dives] and folder[0].rig.endswith("rig.toml")
    for text, key in (("[[dive]]\nfiles = ['a.log']\n", "id"), ("[[dive]]\nid = 'a'\n", "files"),
                      ("[[dive]]\nid = 'a'\nfiles = ['x']\ncolour = 1\n", "colour")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=f"'{key}'"):
            read_manifest(str(bad))
    dup = tmp_path / "dup.toml"
    dup.write_text("[[dive]]\nid = 'a'\nfiles = ['x']\n[[dive]]\nid = 'a'\nfiles = ['y']\n")
    with pytest.raises(ConfigError, match="unique"):
        read_manifest(str(dup))


def test_a_drift_over_the_fleets_dates_is_a_significant_trend_with_its_sign():
    """Seeded: a footprint growing 2 mm a month over a year of weekly dives (fouling) is
    found, with the right sign; the same noise without the drift is not significant."""
    rng = np.random.default_rng(11)
    days = np.arange(52) * 7.0
    noise = rng.normal(0, 0.004, len(days))
    up = trend(days, 0.03 + 0.002 * days / 30 + noise)
    assert up["significant"] and up["slope_per_30_days"] == pytest.approx(0.002, abs=3 * up["stderr_per_30_days"])
    assert up["slope_per_30_days"] > 0
    flat = trend(days, 0.03 + noise)
    assert not flat["significant"]
    df = pd.DataFrame({"id": [f"d{i}" for i in range(52)], "status": "done", "vehicle": "rov-a",
                       "date": [str(pd.Timestamp("2026-01-05") + pd.Timedelta(days=x)) for x in days],
                       "metric.sk_r95_m": 0.03 - 0.002 * days / 30 + noise})
    t = [x for x in fleet_trends(df) if x["quantity"] == "metric.sk_r95_m"][0]
    assert t["significant"] and t["slope_per_30_days"] < 0

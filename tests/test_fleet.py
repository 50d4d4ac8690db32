"""dpreplay batch: a fleet's dives on a Dask LocalCluster with two worker processes;
each dive's outputs are those of ingest + replay on it alone; a broken dive is
reported and the others go on; a second batch skips what is up to date."""

import hashlib
import json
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
    assert str(df["date"].dtype).startswith("datetime64") and df["dpreplay"][:3].notna().all()
    first = read_manifest(manifest)[0]
    assert json.loads(df.loc[0, "inputs_sha256"]) == {os.path.basename(f): hashlib.sha256(open(f, "rb").read()).hexdigest()
                                                     for f in (*first.files, first.rig)}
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
    manifest_sha = hashlib.sha256(open(manifest, "rb").read()).hexdigest()
    assert f"sha256 {manifest_sha}" in html and "settings for every dive</th><td>the defaults" in html
    # a second batch, on a running scheduler (tcp://): everything up to date is skipped; --force redoes it
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster:
        for extra, want in (([], (3, 0, 1)), (["--force"], (0, 3, 1))):
            r = CliRunner().invoke(main, ["batch", manifest, "-o", str(out), "--scheduler", cluster.scheduler_address,
                                          "--json", *extra])
            s = json.loads(r.stdout)
            assert (s["skipped"], s["done"], s["failed"]) == want, r.output
            again = pd.read_parquet(out / "fleet.parquet")
            if not extra:  # a skipped dive keeps the record of the batch that made its outputs
                assert again["done_utc"][:3].tolist() == df["done_utc"][:3].tolist()
    history = [[h["status"] for h in json.loads(x)] for x in again["history"]]
    assert history == [["done", "skipped", "done"]] * 3 + [["failed"] * 3]  # every batch, in order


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
    from dpreplay.report.fleet import fleet_html

    html = fleet_html(df.assign(test="x", verdict="pass", stage="", error=""), [t])
    assert html.count("<figcaption>metric.sk_r95_m over date: dives, the least-squares line per vehicle") == 1
    assert all(f'href="d{i}/report.html"' in html for i in range(52))  # every dive's point opens its report


def test_the_trend_band_is_the_mean_responses_confidence_interval():
    """At the mean date the band's half-width is t(0.975, n-2) s / sqrt(n), and it
    widens as sqrt(1/n + (x - x_bar)^2 / Sxx) away from it (closed form, against
    scipy's linregress for the line)."""
    from scipy import stats

    from dpreplay.report.fleet import line_band

    rng = np.random.default_rng(11)
    x = np.sort(rng.uniform(0, 300, 30))
    y = 2.0 + 0.01 * x + rng.normal(0, 0.5, 30)
    r = stats.linregress(x, y)
    s = np.sqrt(np.sum((y - r.intercept - r.slope * x) ** 2) / 28)
    at = np.array([x.mean(), x.max()])
    line, lo, hi = line_band(x, y, at)
    assert line == pytest.approx(r.intercept + r.slope * at)
    tq = stats.t.ppf(0.975, 28)
    assert (hi - line)[0] == pytest.approx(tq * s / np.sqrt(30))
    sxx = np.sum((x - x.mean()) ** 2)
    assert (hi - line)[1] == pytest.approx(tq * s * np.sqrt(1 / 30 + (x.max() - x.mean()) ** 2 / sxx))
    assert (line - lo) == pytest.approx(hi - line)


def test_a_damping_drift_in_a_simulated_fleet_is_a_significant_trend_of_the_fitted_damping(tmp_path):
    """Two vehicles, ten identification dives each (speed steps, seeded): rov-a's
    damping grows 15 % over its dives (fouling), rov-b's does not. batch --tune
    damping on a LocalCluster: rov-a's fitted damping scale rises significantly,
    rov-b's shows no significant trend. (A scale biased low is expected: the fit's
    thrust gain and damping are collinear in steady motion, see the README.)"""
    from dpreplay.fleet import dask_client, run_fleet
    from dpreplay.report.fleet import fleet_html
    from dpreplay.sim.io import PlantDrift

    dives = []
    for veh, drift in (("rov-a", PlantDrift(damping=0.15)), ("rov-b", PlantDrift())):
        m = write_fleet(10, str(tmp_path / veh), seed=100, duration_s=None, broken=False, scenarios=("speed_steps",),
                        vehicles=(veh,), drift=drift, prefix=veh)
        dives += read_manifest(m)
    with dask_client("local", 2) as client:
        rows = run_fleet(dives, str(tmp_path / "out"), client, tune=("damping",), reports=False)  # reports: tested above
    df = pd.DataFrame(rows)
    assert (df["status"] == "done").all() and df["fit.damping.scale"].notna().all()
    assert (tmp_path / "out" / "rov-a-001" / "tune-damping.toml").exists()
    t = {x["vehicle"]: x for x in fleet_trends(df) if x["quantity"] == "fit.damping.scale"}
    assert t["rov-a"]["significant"] and t["rov-a"]["slope_per_30_days"] > 0
    weeks = 9 * 7 / 30  # the 10 dives span 9 weeks
    a0 = df[df.vehicle == "rov-a"]["fit.damping.scale"].iloc[0]
    assert t["rov-a"]["slope_per_30_days"] * weeks / a0 == pytest.approx(0.15, abs=0.08)
    assert not t["rov-b"]["significant"]
    html = fleet_html(df, list(t.values()))
    assert "fit.damping.scale" in html and "report.html" not in html  # none written, none linked
    assert not (tmp_path / "out" / "rov-a-001" / "report.html").exists()


def test_url_inputs_are_read_with_fsspec(tmp_path):
    """A manifest may name its files by fsspec URL; the worker copies them in and the
    dive runs as from local files (memory:// stands in for s3:// here)."""
    import fsspec

    from dpreplay.fleet import Dive, fetch, run_dive

    m = write_fleet(1, str(tmp_path / "in"), seed=3, duration_s=20.0, broken=False)
    local = read_manifest(m)[0]
    fs = fsspec.filesystem("memory")
    urls = []
    for f in local.files:
        url = f"memory://bucket/{os.path.basename(f)}"
        with fs.open(url, "wb") as out, open(f, "rb") as src:
            out.write(src.read())
        urls.append(url)
    got = fetch(tuple(urls), str(tmp_path / "copies"))
    assert [open(a, "rb").read() for a in got] == [open(b, "rb").read() for b in local.files]
    row = run_dive(Dive("remote", tuple(urls), local.rig), str(tmp_path / "out"))
    alone = run_dive(Dive("local", local.files, local.rig), str(tmp_path / "out"))
    assert row["status"] == alone["status"] == "done"
    assert row["metric.duration_s"] == alone["metric.duration_s"]
    man = tmp_path / "m.toml"
    man.write_text(f"[[dive]]\nid = 'a'\nfiles = ['{urls[0]}']\n")
    assert read_manifest(str(man))[0].files == (urls[0],)
    man.write_text("[[dive]]\nid = 'a'\nfiles = ['nosuchprotocol://x/y.log']\n")
    with pytest.raises(ConfigError, match="nosuchprotocol"):
        read_manifest(str(man))


def test_a_metric_with_one_value_in_every_dive_is_listed_not_drawn():
    """A histogram of five zeros says nothing: the fleet page lists the metric with
    its value, and draws the ones that vary (their dive counts on integer ticks)."""
    from dpreplay.report.fleet import fleet_html

    df = pd.DataFrame({"id": [f"d{k}" for k in range(5)], "date": ["2026-01-0%d" % (k + 1) for k in range(5)],
                       "vehicle": "rov-a", "test": "station_keeping_seabed", "verdict": "pass", "status": "done",
                       "stage": "", "error": "", "metric.saturation_share": 0.0,
                       "metric.sk_r95_m": [0.05, 0.06, 0.04, 0.07, 0.05]})
    html = fleet_html(df, [])
    assert "The same in every dive (not drawn): metric.saturation_share = 0." in html
    assert html.count("<figure") == 1 and "metric.sk_r95_m" in html

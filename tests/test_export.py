"""export: one row per sample instant, units in the file, dtypes kept, flags on request."""

import os

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from click.testing import CliRunner

from dpreplay.cli import main
from dpreplay.export.table import column_names, sample_table
from dpreplay.io.mcapio import load_run

_SK = {}


def _sk(tmp_path_factory):
    """A closed-loop station-keeping trial ingested from its TOGSNAV log and PLC trace."""
    if not _SK:
        d = tmp_path_factory.mktemp("sk")
        res = CliRunner().invoke(main, ["simulate", "station_keeping_seabed", "-o", str(d / "sk.log"), "--run",
                                        str(d / "sk.mcap"), "--seed", "1", "--duration", "120"])
        assert res.exit_code == 0, res.output
        _SK["run"] = load_run(str(d / "sk.mcap"))
        _SK["paths"] = {"run": str(d / "sk.mcap")}
    return _SK["run"], _SK["paths"]


def test_togsnav_plc_run_rows_are_sample_instants_and_none_is_empty(tmp_path_factory, tmp_path):
    run, paths = _sk(tmp_path_factory)
    assert {"togsnav", "plc"} <= set(run.streams)
    out = tmp_path / "x.parquet"
    res = CliRunner().invoke(main, ["export", paths["run"], "-o", str(out), "--columns", "psi,depth,u_bt,v_bt,altitude,tau_X"])
    assert res.exit_code == 0, res.output
    df = pd.read_parquet(out)
    t_nav = run.streams["togsnav"]["t"].to_numpy()
    assert len(df) == len(t_nav) and (df["t"].to_numpy() == t_nav).all()  # the navigation stream's instants
    values = df.drop(columns=["t", "time"])
    assert not values.isna().all(axis=1).any()
    # every instant of either stream, exactly once, with align none
    both = np.union1d(np.rint(t_nav * 1e9), np.rint(run.streams["plc"]["t"].to_numpy() * 1e9))
    table, _ = sample_table(run, ["psi", "tau_X"], align="none")
    assert len(table) == len(both) and not table.drop(columns=["t", "time"]).isna().all(axis=1).any()


def test_units_descriptions_dtypes_and_time(tmp_path_factory, tmp_path):
    run, paths = _sk(tmp_path_factory)
    out = tmp_path / "x.parquet"
    res = CliRunner().invoke(main, ["export", paths["run"], "-o", str(out), "--columns", "psi,n_beams,bottom_lock,sync"])
    assert res.exit_code == 0, res.output
    t = pq.read_table(out)
    assert t.schema.field("psi").metadata[b"unit"] == b"rad"
    assert t.schema.field("t").metadata[b"unit"] == b"s"
    assert b"description" in t.schema.field("n_beams").metadata
    df = t.to_pandas()
    assert df["n_beams"].dtype == np.int8 and df["bottom_lock"].dtype == bool
    assert str(df["sync"].dtype) in ("int64", "Int64")
    start = pd.Timestamp(run.meta["start_time_utc"])
    assert df["time"].iloc[10] == start + pd.Timedelta(int(round(df["t"].iloc[10] * 1e9)), "ns")
    csv = tmp_path / "x.csv"
    res = CliRunner().invoke(main, ["export", paths["run"], "-o", str(csv), "--columns", "psi,u_bt", "--units", "--flags"])
    assert res.exit_code == 0, res.output
    assert pd.read_csv(csv).columns.tolist() == ["t [s]", "time [UTC]", "psi [rad]", "why_psi [1]", "u_bt [m/s]", "why_u_bt [1]"]


def test_align_nearest_and_hold_against_a_hand_computed_case():
    from dpreplay.run import Run

    a = pd.DataFrame({"t": [0.0, 0.1, 0.2, 0.3], "x": [1.0, 2.0, 3.0, 4.0]})
    b = pd.DataFrame({"t": [0.04, 0.26], "y": np.array([10, 20], np.int64)})  # 0.22 s apart
    run = Run({"togsnav": a, "plc": b}, {"togsnav": pd.DataFrame(index=a.index), "plc": pd.DataFrame(index=b.index)},
              pd.DataFrame({"source": [], "position": [], "reason": [], "detail": []}))
    near, _ = sample_table(run, ["x", "y"], "nearest")
    # nearest within half of plc's 0.22 s interval: 0.0->0.04, 0.1->0.04, 0.2->0.26, 0.3->0.26
    assert near["y"].tolist() == [10, 10, 20, 20]
    hold, _ = sample_table(run, ["x", "y"], "hold")
    assert hold["y"].isna().tolist() == [True, False, False, False] and hold["y"].tolist()[1:] == [10, 10, 20]
    none, _ = sample_table(run, ["x", "y"], "none")
    assert len(none) == 6 and none["y"].notna().sum() == 2 and str(none["y"].dtype) == "Int64"


def test_clash_rule_and_unknown_names(tmp_path_factory, tmp_path):
    run, paths = _sk(tmp_path_factory)
    names = column_names(run)
    assert names["psi"] == ("togsnav", "psi")
    res = CliRunner().invoke(main, ["export", paths["run"], "-o", str(tmp_path / "x.csv"), "--columns", "psi,nope"])
    assert res.exit_code == 2 and "no nope" in res.output
    assert not os.path.exists(tmp_path / "x.csv")


def test_export_columns_decodes_only_their_streams(tmp_path_factory, tmp_path):
    from dpreplay.export.table import load_arguments

    run, paths = _sk(tmp_path_factory)
    only, names = load_arguments(paths["run"], ["tau_X", "sync"], None)
    assert only == {"streams": ["plc"], "columns": ["sync", "tau_X"]} and names["psi"] == ("togsnav", "psi")
    assert load_arguments(paths["run"], None, None) == ({}, None)  # no --columns: everything
    assert load_arguments(paths["run"], ["nope"], None) == ({}, None)  # sample_table names what is missing
    out = tmp_path / "x.csv"
    res = CliRunner().invoke(main, ["export", paths["run"], "-o", str(out), "--columns", "tau_X,sync"])
    assert res.exit_code == 0, res.output
    full, _ = sample_table(run, ["tau_X", "sync"])
    pd.testing.assert_frame_equal(pd.read_csv(out)[["tau_X", "sync"]], full[["tau_X", "sync"]].reset_index(drop=True),
                                  check_dtype=False)

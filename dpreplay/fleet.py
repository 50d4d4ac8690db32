"""A fleet's dives: the manifest, one task chain per dive (ingest -> replay ->
metrics and diagnostics -> report) on Dask, and the fleet table.

Each dive is processed by ``run_dive`` alone, from its own files, into its own
folder ``OUTDIR/<dive id>/`` (``run.mcap``, ``report.html``, ``dive.json``): the
task needs nothing from any other dive, so the scheduler may place it on any
worker. A dive whose inputs (sha256), configuration and dpreplay version match
the ``dive.json`` of an earlier batch is skipped; a dive that fails is recorded
with its stage and message and retried by the next batch."""

from __future__ import annotations

import csv
import ctypes
import gc
import json
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass

import fsspec
import pandas as pd

from dpreplay.config import load_toml, to_toml, control_settings, load_rig, replay_settings
from dpreplay.errors import ConfigError, DpreplayError, InputError
from dpreplay.ingest import ingest_files
from dpreplay.io.files import atomic_output
from dpreplay.io.mcapio import save_run
from dpreplay.provenance import applied, file_sha256, now_utc, tool
from dpreplay.replay import replay
from dpreplay.report.plan import default_plan
from dpreplay.report.results import evaluate_run, results_html
from dpreplay.text import dumps, strict
from dpreplay.tune import fragment_header
from dpreplay.tune.damping import damping_scale
from dpreplay.tune.run import tune

@dataclass(frozen=True)
class Dive:
    id: str
    files: tuple  # raw files of the dive (paths)
    rig: str | None = None
    vehicle: str | None = None  # a name for the fleet table (the rig's vehicle model is what replay uses)
    test: str | None = None
    date: str | None = None  # ISO date of the dive (trends are over it)


# ------------------------------------------------------------------ manifests

_KEYS = {"id", "files", "rig", "vehicle", "test", "date"}


def _dive(d: dict, where: str, base: str) -> Dive:
    unknown = set(d) - _KEYS
    if unknown:
        raise ConfigError(f"unknown key (allowed: {', '.join(sorted(_KEYS))})", where, sorted(unknown)[0])
    why = _bad_id(d.get("id"))
    if why:
        raise ConfigError(f"every dive needs an id that can name its folder: {why}", where, "id")
    files = d.get("files")
    if isinstance(files, str):
        files = [f for f in files.split(";") if f.strip()]
    if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
        raise ConfigError("must be a list of the dive's raw files", where, "files")

    def path(p):
        if p.startswith("file://"):
            p = p[len("file://"):]
        elif is_url(p):
            _filesystem(p, where)  # an fsspec URL (s3://, gs://, https://, ...): read by the worker that needs it
            return p
        return p if os.path.isabs(p) else os.path.normpath(os.path.join(base, p))

    for k in ("rig", "vehicle", "test", "date"):
        if d.get(k) is not None and not isinstance(d[k], str):
            raise ConfigError(f"must be a string, not {d[k]!r}", where, k)
    return Dive(d["id"], tuple(path(f.strip()) for f in files), path(d["rig"]) if d.get("rig") else None,
                d.get("vehicle") or None, d.get("test") or None, str(d["date"]) if d.get("date") else None)


MAX_ID_BYTES = 200  # a folder name: file systems allow 255 bytes


def _bad_id(i) -> str | None:
    """Why ``i`` cannot name a dive's folder, or None."""
    if not isinstance(i, str) or not i.strip():
        return "a non-empty name"
    if "/" in i or "\\" in i or i.startswith("."):
        return f"{i[:40]!r} has a '/' or '\\' or starts with '.'"
    if any(ord(c) < 32 or ord(c) == 127 for c in i):
        return f"{i[:40]!r} holds a control character"
    if len(i.encode()) > MAX_ID_BYTES:
        return f"{len(i.encode())} bytes, more than the {MAX_ID_BYTES} a folder name may have here"
    return None


def is_url(p: str) -> bool:
    return "://" in p


#: protocols a dive's file may be fetched from (one remote file each); archives,
#: caches and chained URLs (zip://...::...) are not dive files
REMOTE = ("http", "https", "s3", "s3a", "gs", "gcs", "abfs", "abfss", "az", "ftp", "sftp", "hdfs", "webhdfs",
          "memory")  # memory://: files a program calling run_dive put in fsspec's memory file system


def _filesystem(url: str, where: str = ""):
    """The fsspec filesystem class of a URL, checked without connecting; a ConfigError
    naming the protocol when it is not one of ``REMOTE`` or its package is missing
    (s3:// needs s3fs, gs:// gcsfs, ...)."""
    proto = url.split("://", 1)[0].lower()
    if "::" in url or proto not in REMOTE:
        raise ConfigError(f"{url[:200]}: a dive's file is a path or a URL of one remote file "
                          f"({', '.join(p + '://' for p in REMOTE)}); not '{proto}://'"
                          + (" or a chained URL ('::')" if "::" in url else ""), where or None, "files")
    try:
        return fsspec.get_filesystem_class(proto)
    except (ImportError, ValueError) as e:
        raise ConfigError(f"{url}: the protocol '{proto}' cannot be read here ({e})", where or None, "files") from None


def fetch(files, folder: str) -> tuple:
    """Local paths for a dive's files: URLs copied into ``folder`` (under their own
    names) with fsspec, local paths as they are. A URL that cannot be fetched is an
    ``InputError`` naming it and why."""
    out = []
    for f in files:
        if not is_url(f):
            out.append(f)
            continue
        _filesystem(f)
        os.makedirs(folder, exist_ok=True)
        local = os.path.join(folder, os.path.basename(f.rstrip("/")) or "input")
        try:
            fs, where = fsspec.core.url_to_fs(f)
            with fs.open(where, "rb") as src, atomic_output(local) as dst:
                for block in iter(lambda: src.read(1 << 20), b""):
                    dst.write(block)
        except DpreplayError:
            raise
        except Exception as e:  # noqa: BLE001 - any remote file system's failure, said in one sentence
            why = " ".join(str(e).split())[:200] or type(e).__name__
            raise InputError(f"{f}: cannot be fetched ({why})") from None
        out.append(local)
    return tuple(out)


def read_manifest(path: str) -> list[Dive]:
    """The dives of a manifest: a TOML file (``[[dive]]`` tables), a CSV file (columns
    id, files with ``;`` between files, rig, vehicle, test, date) or a directory with
    one folder per dive (every file in it is a raw file but ``*rig.toml``, which is
    its rig). Relative paths are from the manifest's folder."""
    if os.path.isdir(path):
        dives = []
        for name in sorted(os.listdir(path)):
            d = os.path.join(path, name)
            if not os.path.isdir(d) or name.startswith("."):
                continue
            files = sorted(f for f in os.listdir(d) if not f.startswith(".") and os.path.isfile(os.path.join(d, f)))
            rigs = [f for f in files if f.endswith("rig.toml")]
            raw = [os.path.join(d, f) for f in files if f not in rigs and not f.endswith((".truth.csv", ".json"))]
            if raw:
                dives.append(Dive(name, tuple(raw), os.path.join(d, rigs[0]) if rigs else None))
        if not dives:
            raise ConfigError("no dive folder with files in it", path)
        return dives
    base = os.path.dirname(os.path.abspath(path))
    if path.lower().endswith(".csv"):
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                rows = list(csv.DictReader(fh))
        except (OSError, UnicodeDecodeError, csv.Error) as e:
            raise ConfigError(f"cannot be read as CSV ({e})", path) from None
        dives = [_dive({k: v for k, v in r.items() if v not in (None, "")}, f"{path}, line {i + 2}", base)
                 for i, r in enumerate(rows)]
    else:
        d = load_toml(path)
        if set(d) - {"dive"} or not isinstance(d.get("dive"), list):
            raise ConfigError("a manifest holds [[dive]] tables (id, files, rig, vehicle, test, date)", path)
        dives = [_dive(x, f"{path}, dive {i + 1}", base) for i, x in enumerate(d["dive"])]
    ids = [x.id for x in dives]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ConfigError(f"dive ids must be unique: {', '.join(dup)}", path)
    if not dives:
        raise ConfigError("no dive", path)
    return dives


# ------------------------------------------------------------------ one dive

def dive_key(dive: Dive, settings: dict, local: tuple | None = None) -> dict:
    """What a dive's outputs depend on: its inputs (sha256, of ``local`` copies of URL
    inputs), the settings, the version and the code itself (a hash of dpreplay's
    sources: an edit or upgrade redoes the dive)."""
    inputs = {f: file_sha256(loc) for f, loc in zip(dive.files, local or dive.files)}
    if dive.rig:
        inputs[dive.rig] = file_sha256(dive.rig)
    return {**tool(), "settings": settings, "inputs": inputs, "test": dive.test}


def _write_json(path: str, obj) -> None:
    with atomic_output(path) as fh:
        fh.write(dumps(obj, sort_keys=True).encode())


def dive_row(dive: Dive, run, ev: dict) -> dict:
    """The dive's line of the fleet table: ids, the report's metrics and criteria levels, diagnostics."""
    row = {"id": dive.id, "date": dive.date, "vehicle": dive.vehicle, "test": ev.get("test"), "verdict": ev["verdict"]}
    row.update({f"metric.{k}": strict(v) for k, v in ev["metrics"].items()})
    row.update({f"level.{c['metric']}": c["level"] for c in ev["criteria"]})
    diag = run.meta.get("replay", {}).get("diagnostics", {})
    for s in ("bottom_track", "water_track", "depth", "altitude"):
        d = diag.get(s) or {}
        row[f"diag.{s}.updates"] = d.get("updates", 0)
        row[f"diag.{s}.nis_outside_share"] = strict(d.get("nis_outside_share"))
        row[f"diag.{s}.gate_rejected_share"] = strict(d.get("gate_rejected_share"))
    row["diag.overall"] = diag.get("overall", "n/a")
    return row


TUNE_TARGETS = ("ekf", "damping")


def fit_row(target: str, res, model) -> dict:
    """A fit's values (and their uncertainties) as fleet-table columns ``fit.<target>.*``."""
    s, row = res.summary, {f"fit.{target}.converged": bool(res.converged)}
    if target == "damping":
        for k, f in s.get("fits", {}).items():
            if isinstance(f, dict) and "d_q" in f:
                key = k.replace(" ", "_")
                row[f"fit.damping.{key}"], row[f"fit.damping.{key}_std"] = f["d_q"], f["d_q_std"]
        for axis, g in s.get("thrust_gain", {}).items():
            if g.get("identifiable"):
                row[f"fit.thrust_gain.{axis}"], row[f"fit.thrust_gain.{axis}_std"] = g["k"], g["k_std"]

        row["fit.damping.scale"], row["fit.damping.scale_std"] = damping_scale(s, model)
    elif target == "ekf":
        for which in ("horizontal", "vertical"):
            for name, p in (s.get(which) or {}).get("params", {}).items():
                if p.get("identifiable"):
                    row[f"fit.ekf.{which}.{name}"] = p["value"]
                    row[f"fit.ekf.{which}.{name}_log10_std"] = p.get("log10_std")
    return {k: strict(v) for k, v in row.items()}


def _tune(target: str, run, cfg, ctrl, model, folder: str) -> dict:
    """One fit of the dive, its fragment written next to its Run; a dive that cannot
    tell the parameters says so in its row (the fit is data, not a failure)."""
    try:
        res = tune(target, [run], [], cfg, ctrl, model)
    except DpreplayError as e:
        return {f"fit.{target}.converged": False, f"fit.{target}.note": str(e)}

    head = fragment_header(res, f"dpreplay batch --tune {target}")
    with atomic_output(os.path.join(folder, f"tune-{target}.toml")) as fh:
        fh.write(to_toml(res.fragment, head).encode())
    row = fit_row(target, res, model)
    if res.warnings:
        row[f"fit.{target}.note"] = "; ".join(res.warnings)[:500]
    return row


def _stamp(path: str) -> dict:
    """A dive's dive.json, {} when there is none (or it cannot be read: the dive is redone)."""
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return {}


def _failed_history(path: str, stage: str, msg: str) -> list:
    """A failure appended to the dive's history (its last good outputs and key kept)."""
    old = _stamp(path)
    history = old.get("history", []) + [{"at": now_utc(), "status": "failed", "stage": stage, "error": msg}]
    if os.path.isdir(os.path.dirname(path)):
        _write_json(path, {**old, "history": history})
    return history


def run_dive(dive: Dive, outdir: str, configs=(), sets=(), force: bool = False, tune=(), reports: bool = True) -> dict:
    """One dive, start to end, into ``outdir/<id>/``: the fleet table's row with
    ``status`` done, skipped (outputs up to date) or failed (``stage``, ``error``);
    ``reports=False`` leaves out the dive's report.html (its figures are most of a
    short dive's time)."""
    folder = os.path.join(outdir, dive.id)
    stage = "read"
    t0 = time.perf_counter()
    try:
        settings = {"configs": {p: file_sha256(p) for p in configs}, "sets": list(sets), "tune": list(tune),
                    **({} if reports else {"reports": False})}
        files = fetch(dive.files, os.path.join(folder, "inputs"))
        key = dive_key(dive, settings, files)
        stamp = os.path.join(folder, "dive.json")
        old = _stamp(stamp)
        if not force and old.get("key") == key and old.get("status") == "done":
            history = old.get("history", []) + [{"at": now_utc(), "status": "skipped"}]
            _write_json(stamp, {**old, "history": history})
            return {**old["row"], "status": "skipped", "history": json.dumps(history)}
        os.makedirs(folder, exist_ok=True)

        stage = "ingest"
        rig = load_rig(dive.rig)
        run = ingest_files(list(files), rig)
        if run.parser_totals().get("lines_accepted", 0) == 0:
            raise ValueError("no line of the dive's files was accepted")
        nav = run.primary
        if nav not in ("togsnav", "pd0") or len(run.streams[nav]) == 0:
            raise ValueError("no navigation stream (TOGSNAV or PD0) with samples: nothing to replay "
                             f"({run.parser_totals().get('rejected_by_reason', {})} rejected)")
        stage = "replay"
        cfg, model = replay_settings(configs, sets)
        ctrl = control_settings(configs, sets)
        out = replay(run, cfg, model, control=ctrl, applied=applied(configs, sets))
        save_run(out, os.path.join(folder, "run.mcap"))
        stage = "metrics"

        plan = default_plan()
        ev = evaluate_run(out, plan, "run.mcap", dive.test)
        row = dive_row(dive, out, ev)
        for target in tune:
            stage = f"tune {target}"
            row.update(_tune(target, out, cfg, ctrl, model, folder))
        row["report"] = "report.html" if reports else None
        if reports:
            stage = "report"

            summ = {"plan": plan.title, "overall": ev["verdict"], "runs": [ev]}
            with atomic_output(os.path.join(folder, "report.html")) as fh:
                fh.write(results_html([out], [f"{dive.id}/run.mcap"], plan, summ).encode())
        row.update(status="done", stage=None, error=None, seconds=round(time.perf_counter() - t0, 3),
                   done_utc=now_utc(), dpreplay=f"{key['version']} ({key['code']})",
                   inputs_sha256=json.dumps({os.path.basename(f): h for f, h in key["inputs"].items()}, sort_keys=True))
        history = old.get("history", []) + [{"at": row["done_utc"], "status": "done"}]
        _write_json(stamp, {"key": key, "status": "done", "row": row, "history": history})
        return {**row, "history": json.dumps(history)}
    except Exception as e:  # noqa: BLE001 - a dive's failure is data for the fleet table, not the batch's end

        said = str(e) if isinstance(e, (DpreplayError, ValueError)) else f"{type(e).__name__}: {e}"
        msg = " ".join(said.split())[:500]
        history = _failed_history(os.path.join(folder, "dive.json"), stage, msg)
        return {"id": dive.id, "date": dive.date, "vehicle": dive.vehicle, "test": dive.test, "verdict": "n/a",
                "status": "failed", "stage": stage, "error": msg, "history": json.dumps(history)}
    finally:
        release_memory()


_BASE_RSS: list = []  # this worker's resident memory after its first dive
TRIM_ABOVE_MB = 256.0


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError):
        return 0.0


def release_memory() -> None:
    """Hand freed memory back to the system when a worker has grown by more than
    TRIM_ABOVE_MB since its first dive. Without it glibc keeps the fragments of
    each dive's arrays (the save's threads have their own arenas): a worker grew
    about 3 MB per 10-minute dive, 1.26 GB after 200. A trim costs about 0.4 s,
    so it is done only when the growth is there."""
    now = _rss_mb()
    if not _BASE_RSS:
        _BASE_RSS.append(now)
        return
    if now < _BASE_RSS[0] + TRIM_ABOVE_MB:
        return
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim this way
        pass


# ------------------------------------------------------------------ the fleet

def local_client(workers: int | None = None):
    """A distributed LocalCluster on this machine: one single-threaded worker process per core."""
    from distributed import Client, LocalCluster  # 0.5 s to import: only for work on Dask (tune imports this module)

    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
    return Client(cluster)


@contextmanager
def dask_client(scheduler: str = "local", workers: int | None = None):
    """A Dask client for the duration of a ``with``: a LocalCluster of this machine
    (``local_client``, closed after) or a running scheduler at ``tcp://HOST:PORT``."""
    from distributed import Client

    client = local_client(workers) if scheduler == "local" else Client(scheduler)
    try:
        yield client
    finally:
        cluster = getattr(client, "cluster", None)
        client.close()
        if scheduler == "local" and cluster is not None:
            cluster.close()


def run_fleet(dives: list, outdir: str, client, configs=(), sets=(), force: bool = False, progress=None,
              tune=(), reports: bool = True) -> list[dict]:
    """Every dive as one task on ``client``; rows in manifest order. ``progress(row)`` per finished dive."""
    from distributed import as_completed

    futures = client.map(run_dive, dives, outdir=outdir, configs=tuple(configs), sets=tuple(sets), force=force,
                         tune=tuple(tune), reports=reports, pure=False, key=[f"dive-{d.id}" for d in dives])
    rows = {}
    for fut in as_completed(futures):
        row = fut.result()
        rows[row["id"]] = row
        if progress:
            progress(row)
    return [rows[d.id] for d in dives]


def fleet_frame(rows: list):
    df = pd.DataFrame(rows)
    for c in ("stage", "error"):
        if c not in df:
            df[c] = None
    return df

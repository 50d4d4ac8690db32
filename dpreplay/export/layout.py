"""A Foxglove layout for one Run: the shipped template (3D vehicle, position,
velocity, depth, heading, innovations, forces, thrusters, modes, events) cut to
the topics and fields the Run holds. The navigation plots follow the Run's own
stream (``/togsnav`` or ``/pd0``), the thruster plot lists the vehicle's
thrusters, and a panel left with nothing to draw is taken out of the layout.
Pure: topics and fields in, the layout's JSON object out."""

from __future__ import annotations

import json
import re
from importlib import resources


def template() -> dict:
    return json.loads(resources.files("dpreplay.data").joinpath("foxglove-layout.json").read_text())


def _thruster_key(field: str) -> tuple:
    return tuple(int(x) if x.isdigit() else x for x in re.split(r"(\d+)", field))


def _path(value: str) -> dict:
    return {"value": value, "enabled": True, "timestampMethod": "receiveTime"}


def _has(topics: dict, value: str) -> bool:
    topic, _, field = value.partition(".")
    return topic in topics and (not field or field.split(".")[0] in topics[topic])


def _prune(node, keep: set):
    """The mosaic tree with the panels not in ``keep`` taken out (a split left
    with one side becomes that side)."""
    if isinstance(node, str):
        return node if node in keep else None
    a, b = _prune(node["first"], keep), _prune(node["second"], keep)
    if a is None or b is None:
        return a if b is None else b
    return {**node, "first": a, "second": b}


def layout_for(topics: dict[str, set[str]], nav: str | None) -> dict:
    """The layout for a Run whose topics are ``topics`` (topic -> its fields) and
    whose navigation stream is ``nav``."""
    out = template()
    cfg = out["configById"]
    for key, panel in list(cfg.items()):
        if "paths" in panel:
            paths = []
            for p in panel["paths"]:
                v = p["value"].replace("/togsnav.", f"/{nav}.") if nav else p["value"]
                paths.append({**p, "value": v})
            if key == "Plot!thrusters":
                fields = sorted((f for f in topics.get("/control", ()) if re.fullmatch(r"thrust_\w+", f)),
                                key=_thruster_key)
                paths = [_path(f"/control.{f}") for f in fields]
            panel["paths"] = [p for p in paths if _has(topics, p["value"])]
            if not panel["paths"]:
                del cfg[key]
        elif "topics" in panel:
            panel["topics"] = {t: v for t, v in panel["topics"].items() if t in topics}
            if not panel["topics"]:
                del cfg[key]
        elif "topicPath" in panel and not _has(topics, panel["topicPath"]):
            del cfg[key]
    out["layout"] = _prune(out["layout"], set(cfg))
    return out

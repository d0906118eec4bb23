"""Arm parameter files: what ``robosync identify`` writes and a scenario takes as its robots.

A JSON document ``{"kind": "LumpedArm", "params": {...}, ...}``; ``params`` holds the ``LumpedArm``'s
fields (pairs as two-element lists), anything else (the fit's report) is kept for the reader.

>>> from envs.robosync.dynamics import ArmParams, LumpedArm
>>> import tempfile, pathlib
>>> path = pathlib.Path(tempfile.mkdtemp()) / "arm.json"
>>> save_arm(LumpedArm.from_arm(ArmParams()), path)
>>> load_arm(path) == LumpedArm.from_arm(ArmParams())
True
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

from envs.robosync.dynamics import LumpedArm


def save_arm(arm: LumpedArm, path, **extra) -> None:
    """Write ``arm`` (and any JSON-able ``extra`` entries, e.g. the fit's report) to ``path``."""
    doc = {"kind": "LumpedArm", "params": dataclasses.asdict(arm), **extra}
    pathlib.Path(path).write_text(json.dumps(doc, indent=2) + "\n")


def load_arm(path) -> LumpedArm:
    """The ``LumpedArm`` of a parameter file (validated as on construction)."""
    doc = json.loads(pathlib.Path(path).read_text())
    if doc.get("kind") != "LumpedArm" or not isinstance(doc.get("params"), dict):
        raise ValueError(f"{path}: not an arm parameter file (expected kind 'LumpedArm' and a 'params' object)")
    return LumpedArm(**doc["params"])

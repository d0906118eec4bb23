"""The leaderboard's results store: one JSON record per (policy, scenario, seed), keyed by versions.

``results.jsonl`` holds one record per line, appended (one ``write`` on an ``O_APPEND`` file,
then ``fsync``) as each episode finishes, so an interrupted run loses only the episodes in
flight; a partial last line is dropped on the next load. Every other file is written atomically
(a temporary file, then ``os.replace``).

A record is re-used only while its ``policy_version`` and ``scenario_version`` are the current
ones. Both are built from explicit versions, never from hashes of whole packages, so a comment
or a refactor that keeps behaviour re-scores nothing:

* ``policy_version`` (``baselines.protocol.policies.policy_version``): ``v<N>`` for a built-in policy,
  a factory's ``version()`` or its module file's hash for any other;
* ``scenario_version``: the env's ``ENV_VERSION``, the suite's name and ``version``, the
  scoring version the suite is scored by (``baselines.protocol.scoring.scoring_version``: 1 for v0 and
  v1, whose stored keys stay as they were) and, if any, a hash of the overrides.

A record's ``policy`` is the leaderboard row (``baselines.protocol.policies.policy_name``); a run
folder's records also say which folder they came from (``model``), so a refusal to replace a row with
another model's (``baselines.leaderboard.check_same_models``) can name both.

>>> from envs.robosync.suites import SUITES
>>> scenario_version(SUITES["v0"], {})
'env0-v0.1-scoring1'
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

from baselines.protocol.outputs import write_atomic
from baselines.protocol.scoring import scoring_version
from envs.robosync.suites import ENV_VERSION

RESULTS = "results.jsonl"
__all__ = ["RESULTS", "ResultStore", "episode_key", "scenario_version", "version_key", "write_atomic"]


def scenario_version(suite, overrides: dict) -> str:
    """The version key of ``suite``'s scenarios run with ``overrides`` (same for every scenario
    of the suite: the suite is versioned as a whole)."""
    key = f"env{ENV_VERSION}-{suite.name}.{suite.version}-scoring{scoring_version(suite)}"
    if overrides:
        key += "-" + hashlib.sha256(json.dumps(overrides, sort_keys=True).encode()).hexdigest()[:16]
    return key


def version_key(r: dict) -> tuple:
    """What a stored record was made by: the episode and the versions."""
    return (r["policy"], r["scenario"], r["seed"], r["policy_version"], r["scenario_version"])


def episode_key(r: dict) -> tuple:
    """Which episode a record is, whatever made it."""
    return (r["policy"], r["scenario"], r["seed"], json.dumps(r.get("overrides", {}), sort_keys=True))


class ResultStore:
    """``results.jsonl``: one JSON record per line, appended atomically per episode."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def load(self) -> list[dict]:
        """Every readable record; a partial last line (an interrupted write) is cut off the file."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        lines = data[:end].splitlines()
        if end < len(data):
            os.truncate(self.path, end)
            print(f"{self.path}: dropped a partial last line (interrupted write)", file=sys.stderr)
        records = []
        for n, line in enumerate(lines, 1):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                rec = None
            if isinstance(rec, dict) and "policy_version" in rec:
                records.append(rec)
            elif line.strip():
                print(f"{self.path}:{n}: skipped an unreadable record", file=sys.stderr)
        return records

    def append(self, record: dict) -> None:
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)

    def rewrite(self, records: list[dict]) -> None:
        """Replace the file (atomically) by ``records``, sorted by episode then versions."""
        records = sorted(records, key=lambda r: (*episode_key(r), r["policy_version"], r["scenario_version"]))
        write_atomic(self.path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in records).encode())

    def merge(self, stored: list[dict], current: list[dict]) -> list[dict]:
        """What to keep after a run: the ``current`` records, and stored ones of episodes the
        run did not ask for (other policies, seeds or overrides); superseded versions go."""
        live = {version_key(r) for r in current}
        episodes = {episode_key(r) for r in current}
        index = {version_key(r): r for r in [*stored, *current]}
        return [r for k, r in index.items() if k in live or episode_key(r) not in episodes]

"""The resumable cache of a bench folder: one JSON line per finished task, appended (and
flushed) as each one ends, so an interrupted run loses at most the tasks in flight.

A row is reused when (stream hash, estimator, config hash, code version) match: the same
events through the same estimator with the same settings by the same code give the same
figures (both estimators are deterministic on a seeded stream). Failed tasks are not kept:
a rerun tries them again.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

CACHE_NAME = "cache.jsonl"


def cache_key(stream_hash: str, estimator: str, config_hash: str, version: str) -> str:
    return f"{stream_hash}|{estimator}|{config_hash}|{version}"


class Cache:
    def __init__(self, folder: Path | None):
        self.path = folder / CACHE_NAME if folder is not None else None
        self.rows: dict[str, dict] = {}
        self.error: str | None = None  # why the file stopped taking rows (a full disk)
        if self.path is not None and self.path.exists():
            self._load()

    def _load(self) -> None:
        bad = 0
        for line in self.path.read_text().splitlines():
            try:
                entry = json.loads(line)
                self.rows[entry["key"]] = entry["row"]
            except (ValueError, KeyError, TypeError):
                bad += 1  # a line cut short by an interrupted run
        if bad:
            print(f"rosam: warning: {bad} unreadable line(s) in {self.path} ignored", file=sys.stderr)

    def get(self, key: str) -> dict | None:
        return self.rows.get(key)

    def put(self, key: str, row: dict) -> None:
        if row.get("error"):
            return
        self.rows[key] = row
        if self.path is not None and self.error is None:
            try:
                with self.path.open("a") as f:
                    f.write(json.dumps({"key": key, "row": row}, allow_nan=True) + "\n")
            except OSError as e:  # the bench goes on; run_bench says the cache is incomplete
                self.error = e.strerror or str(e)

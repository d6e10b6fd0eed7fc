"""The console's database: SQLite in WAL mode.

Tables: `shows` (configuration, start/stop times, statistics), `motion` (one row per
estimated frame set of a show, keyed by its `seq`, the show's running count of frame sets,
since a looping recording's frame numbers start again with every take: the estimate record
of docs/formats.md, zlib-compressed JSON),
`camera_sets` (the camera set JSON, areas included) and `assets` (bodies and dictionaries:
files on disk referenced by name). A show's motion is written by its pipeline thread in
small transactions (at most `flush_s` apart), so a killed server loses at most that much.

Writes go through one connection under one lock; reads use connections of their own (one
per thread, and one per motion export), so in WAL mode a long export or a busy client
never waits on the show's motion writes, nor they on it.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS shows (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    stopped_at REAL,
    state TEXT NOT NULL,
    config TEXT NOT NULL,
    stats TEXT NOT NULL DEFAULT '{}',
    error TEXT
);
CREATE TABLE IF NOT EXISTS motion (
    show_id INTEGER NOT NULL REFERENCES shows(id),
    frame INTEGER NOT NULL,
    t REAL NOT NULL,
    record BLOB NOT NULL,
    take INTEGER,
    PRIMARY KEY (show_id, frame)
);
CREATE TABLE IF NOT EXISTS camera_sets (
    name TEXT PRIMARY KEY,
    data TEXT NOT NULL,
    updated_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS assets (
    kind TEXT NOT NULL,
    name TEXT NOT NULL,
    path TEXT NOT NULL,
    created_at REAL NOT NULL,
    meta TEXT NOT NULL DEFAULT '{}',
    PRIMARY KEY (kind, name)
);
"""

ASSET_KINDS = ("body", "dictionary")


#: Records per fetch when a show's motion is read (bounds the memory of an export).
MOTION_BATCH = 2000


class Store:
    """Thread-safe access to the database: one write connection under a lock (writes are
    small), read connections per thread that take no lock (WAL readers see the last commit)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        # NORMAL: a committed transaction survives a killed process (not a power cut).
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(SCHEMA)
        columns = {row[1] for row in self._db.execute("PRAGMA table_info(motion)")}
        if "take" not in columns:  # a database of an earlier version: its rows keep take NULL
            self._db.execute("ALTER TABLE motion ADD COLUMN take INTEGER")
        self._lock = threading.Lock()
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []
        self._recover_interrupted()

    def close(self) -> None:
        with self._lock:
            for c in self._readers:
                c.close()
            self._readers.clear()
            self._db.close()

    def _open_reader(self) -> sqlite3.Connection:
        """A read-only connection (usable from any thread: `close` may come from another)."""
        db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        db.execute("PRAGMA query_only=ON")
        return db

    def _reader(self) -> sqlite3.Connection:
        """This thread's read connection."""
        db: sqlite3.Connection | None = getattr(self._local, "db", None)
        if db is None:
            db = self._local.db = self._open_reader()
            with self._lock:
                self._readers.append(db)
        return db

    def _recover_interrupted(self) -> None:
        """Shows left 'running' by a killed server are marked interrupted; their motion stays."""
        with self._lock:
            self._db.execute(
                "UPDATE shows SET state='interrupted', stopped_at=COALESCE(stopped_at, ?) WHERE state IN "
                "('running', 'starting')",
                (time.time(),),
            )

    # ----------------------------------------------------------------- shows

    def create_show(self, name: str, config: dict[str, Any]) -> int:
        with self._lock:
            cur = self._db.execute(
                "INSERT INTO shows (name, created_at, state, config) VALUES (?, ?, 'created', ?)",
                (name, time.time(), json.dumps(config)),
            )
            return int(cur.lastrowid or 0)

    def update_show(self, show_id: int, **fields: Any) -> None:
        allowed = {"state", "started_at", "stopped_at", "stats", "error"}
        bad = set(fields) - allowed
        if bad:
            raise ValueError(f"unknown show fields {sorted(bad)}")
        if "stats" in fields:
            fields["stats"] = json.dumps(fields["stats"])
        sets = ", ".join(f"{k}=?" for k in fields)
        with self._lock:
            self._db.execute(f"UPDATE shows SET {sets} WHERE id=?", (*fields.values(), show_id))

    def show(self, show_id: int) -> dict[str, Any] | None:
        row = (
            self._reader()
            .execute(
                "SELECT id, name, created_at, started_at, stopped_at, state, config, stats, error, "
                "(SELECT COUNT(*) FROM motion m WHERE m.show_id = shows.id) FROM shows WHERE id=?",
                (show_id,),
            )
            .fetchone()
        )
        return None if row is None else _show_row(row)

    def shows(self) -> list[dict[str, Any]]:
        rows = (
            self._reader()
            .execute(
                "SELECT id, name, created_at, started_at, stopped_at, state, config, stats, error, "
                "(SELECT COUNT(*) FROM motion m WHERE m.show_id = shows.id) FROM shows ORDER BY id DESC"
            )
            .fetchall()
        )
        return [_show_row(r) for r in rows]

    # ----------------------------------------------------------------- motion

    def append_motion(self, show_id: int, records: list[dict[str, Any]]) -> None:
        """One transaction for a batch of estimate records (docs/formats.md schema)."""
        if not records:
            return
        rows = [
            (show_id, r.get("seq", r["frame"]), r["t"], zlib.compress(json.dumps(r).encode(), 1), r.get("take", 0))
            for r in records
        ]
        with self._lock:
            self._db.execute("BEGIN")
            self._db.executemany(
                "INSERT OR REPLACE INTO motion (show_id, frame, t, record, take) VALUES (?, ?, ?, ?, ?)", rows
            )
            self._db.execute("COMMIT")

    def motion_json(
        self, show_id: int, take: int | None = None, start_s: float | None = None, end_s: float | None = None
    ) -> Iterator[bytes]:
        """The show's records in the order they were estimated (only those of `take` and of
        rows stored before takes had a column; only those whose `t`, the seconds of their
        take, lies in [start_s, end_s]), each as the JSON text it was stored as (UTF-8, no
        newline). Read in batches on a connection of its own, which may be iterated from any
        thread (a streamed answer moves between worker threads)."""
        where: list[str] = ["show_id=?"]
        args: list[float] = [show_id]
        if take is not None:
            where.append("(take=? OR take IS NULL)")
            args.append(take)
        if start_s is not None:
            where.append("t>=?")
            args.append(start_s)
        if end_s is not None:
            where.append("t<=?")
            args.append(end_s)
        db = self._open_reader()
        try:
            cur = db.execute(f"SELECT record FROM motion WHERE {' AND '.join(where)} ORDER BY frame", args)
            while rows := cur.fetchmany(MOTION_BATCH):
                for (blob,) in rows:
                    yield zlib.decompress(blob)
        finally:
            db.close()

    def motion(
        self, show_id: int, take: int | None = None, start_s: float | None = None, end_s: float | None = None
    ) -> Iterator[dict[str, Any]]:
        """The show's records in the order they were estimated (of one take: `take`; of the
        seconds [start_s, end_s] of their take)."""
        for text in self.motion_json(show_id, take, start_s, end_s):
            rec = json.loads(text)
            if take is None or rec.get("take", 0) == take:
                yield rec

    def next_run(self, show_id: int) -> tuple[int, int]:
        """Where another run of the show goes on in its stored motion: the next record number
        and the next take (0, 0 for a show that has none)."""
        row = (
            self._reader()
            .execute("SELECT MAX(frame), MAX(COALESCE(take, 0)) FROM motion WHERE show_id=?", (show_id,))
            .fetchone()
        )
        return (0, 0) if row is None or row[0] is None else (int(row[0]) + 1, int(row[1]) + 1)

    def take_spans(self, show_id: int) -> list[dict[str, Any]]:
        """Per take of the show's stored motion, in order: its records and the first and last
        `t` (seconds of the take)."""
        rows = self._reader().execute(
            "SELECT COALESCE(take, 0), COUNT(*), MIN(t), MAX(t) FROM motion WHERE show_id=? GROUP BY 1 ORDER BY 1",
            (show_id,),
        )
        return [{"take": int(k), "records": int(n), "start_s": float(a), "end_s": float(b)} for k, n, a, b in rows]

    def takes(self, show_id: int) -> list[int]:
        """The takes of a show's stored motion, in order (those stored before takes had a
        column count as take 0)."""
        rows = self._reader().execute(
            "SELECT DISTINCT COALESCE(take, 0) FROM motion WHERE show_id=? ORDER BY 1", (show_id,)
        )
        return [int(r[0]) for r in rows]

    # ----------------------------------------------------------------- camera sets

    def put_camera_set(self, name: str, data: dict[str, Any]) -> None:
        with self._lock:
            self._db.execute(
                "INSERT OR REPLACE INTO camera_sets (name, data, updated_at) VALUES (?, ?, ?)",
                (name, json.dumps(data), time.time()),
            )

    def camera_set(self, name: str) -> dict[str, Any] | None:
        row = self._reader().execute("SELECT data FROM camera_sets WHERE name=?", (name,)).fetchone()
        return None if row is None else json.loads(row[0])

    def camera_sets(self) -> list[str]:
        return [r[0] for r in self._reader().execute("SELECT name FROM camera_sets ORDER BY name")]

    # ----------------------------------------------------------------- bodies, dictionaries

    def put_asset(self, kind: str, name: str, path: Path, meta: dict[str, Any] | None = None) -> None:
        if kind not in ASSET_KINDS:
            raise ValueError(f"asset kind must be one of {ASSET_KINDS}, got {kind!r}")
        with self._lock:
            self._db.execute(
                "INSERT OR REPLACE INTO assets (kind, name, path, created_at, meta) VALUES (?, ?, ?, ?, ?)",
                (kind, name, str(path), time.time(), json.dumps(meta or {})),
            )

    def asset(self, kind: str, name: str) -> dict[str, Any] | None:
        row = (
            self._reader()
            .execute("SELECT name, path, created_at, meta FROM assets WHERE kind=? AND name=?", (kind, name))
            .fetchone()
        )
        return None if row is None else _asset_row(row)

    def assets(self, kind: str) -> list[dict[str, Any]]:
        rows = (
            self._reader()
            .execute("SELECT name, path, created_at, meta FROM assets WHERE kind=? ORDER BY name", (kind,))
            .fetchall()
        )
        return [_asset_row(r) for r in rows]


def _show_row(row: tuple) -> dict[str, Any]:
    keys = ("id", "name", "created_at", "started_at", "stopped_at", "state", "config", "stats", "error", "frames")
    d = dict(zip(keys, row, strict=True))
    d["config"] = json.loads(d["config"])
    d["stats"] = json.loads(d["stats"])
    return d


def _asset_row(row: tuple) -> dict[str, Any]:
    return {"name": row[0], "path": row[1], "created_at": row[2], "meta": json.loads(row[3])}

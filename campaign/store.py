"""The campaign's results: a folder of Parquet files, one row per key (seed, N, mode).

Layout of an output folder:

* `part-<time>-<random>.parquet` — rows, written by the client only (one writer, so a
  result that Dask happens to compute twice is still written once). A file appears
  atomically: it is written and fsynced as `.incoming-<name>.tmp`, then hard-linked to its
  final name (which fails rather than replace an existing file) and the temporary name
  removed. A crash leaves at most a `.incoming-*.tmp` file, never half a part.
* `.lock` — held (flock) by the one campaign writing the folder.

Every part carries Parquet key-value metadata `dcmg-campaign` =
`{"format": "dcmg-campaign/1", "fingerprint": <Spec.fingerprint()>}`. Opening a folder
reads every `*.parquet` in it completely and refuses (StoreError, nothing touched) a file
that is not readable Parquet, has no such metadata, has another format or fingerprint, or
has other columns, and a key that appears twice. Columns added to the row schema after
datasets were first written (`ADDED`) may be missing from a part: they read as null there
(a value that was not recorded then), so an older dataset stays readable and extendable.

Uses pyarrow.
"""

from __future__ import annotations

import fcntl
import json
import os
import pathlib
import secrets
import time
from typing import Any, Iterable

import pyarrow as pa
import pyarrow.parquet as pq

from .spec import Spec

FORMAT = "dcmg-campaign/1"
META_KEY = b"dcmg-campaign"
KEY = ("seed", "n_dgs", "mode")

_FIXED: list[tuple[str, pa.DataType]] = [
    ("seed", pa.int64()), ("n_dgs", pa.int64()), ("mode", pa.string()),
    ("design", pa.string()), ("control", pa.int64()),
    ("status", pa.string()), ("stage", pa.string()), ("error", pa.string()),
    ("worker", pa.string()), ("dcmg_version", pa.string()), ("reproduce", pa.string()),
    ("n_lines", pa.int64()), ("n_links", pa.int64()),
    ("cert_holds", pa.bool_()), ("cert_performance_output", pa.string()),
    ("cert_gamma", pa.float64()), ("cert_hinf_performance", pa.float64()),
    ("cert_gamma_all", pa.float64()), ("cert_hinf_norm", pa.float64()), ("cert_max_real_eig", pa.float64()),
    ("recheck_abscissa", pa.float64()), ("recheck_hinf_performance", pa.float64()),
    ("recheck_hinf_all", pa.float64()), ("recheck_agrees", pa.bool_()), ("recheck_confirms", pa.bool_()),
    ("recheck_notes", pa.string()),
    ("robust_present", pa.bool_()), ("robust_holds", pa.bool_()), ("robust_fraction", pa.float64()),
    ("robust_gamma", pa.float64()), ("box_points", pa.int64()), ("box_abscissa_max", pa.float64()),
    ("box_hinf_max", pa.float64()), ("box_confirms", pa.bool_()),
    ("secondary_holds", pa.bool_()), ("secondary_error", pa.string()),
    # the designed sharing network (DESIGN-FORMAT.md `secondary`; null where the design has none)
    ("sec_links", pa.int64()), ("sec_candidates", pa.int64()), ("sec_cost", pa.float64()),
    ("sec_n_minus_1", pa.bool_()), ("sec_tau_max_s", pa.float64()),
    ("discards", pa.int64()),
    ("time_synthesize_s", pa.float64()), ("time_recheck_s", pa.float64()), ("time_secondary_s", pa.float64()),
    ("time_package_s", pa.float64()), ("time_design_task_s", pa.float64()), ("time_simulate_s", pa.float64()),
    ("time_task_s", pa.float64()),
]
SCENARIO_METRICS: list[tuple[str, pa.DataType]] = [
    ("worst_dev_v", pa.float64()), ("settling_s", pa.float64()), ("spread_end", pa.float64()), ("discards", pa.int64()),
]


# metrics of a run with the converters' limits on (`<DG>.limit` outputs, campaign.scenarios)
LIMIT_METRICS: list[tuple[str, pa.DataType]] = [("limited_fraction", pa.float64()), ("limited_max", pa.int64())]
# metrics of a run of a `release` scenario, and of one with the limits on (campaign.scenarios)
RELEASE_METRICS: list[tuple[str, pa.DataType]] = [("release_dev_v", pa.float64()), ("release_band_s", pa.float64())]
RELEASE_LIMIT_METRICS: list[tuple[str, pa.DataType]] = [("release_bound_v", pa.float64())]
# fixed columns added after the first datasets (read as null from a part without them)
ADDED = frozenset({"sec_links", "sec_candidates", "sec_cost", "sec_n_minus_1", "sec_tau_max_s"})


class StoreError(RuntimeError):
    """The output folder cannot be used as it is; the message says which file and why."""


def schema(spec: Spec) -> pa.Schema:
    """The row schema of `spec`: the fixed columns, then 4 per scenario variant (6 with the
    converters' limits on; 2 more in a `release` scenario, 3 with the limits on)."""
    fields = list(_FIXED)
    for sc in spec.scenarios:
        for v in sc.variants():
            metrics = SCENARIO_METRICS + (LIMIT_METRICS if v.limits else [])
            if sc.kind == "release":
                metrics = metrics + RELEASE_METRICS + (RELEASE_LIMIT_METRICS if v.limits else [])
            fields += [(f"{v.prefix}_{name}", kind) for name, kind in metrics]
    return pa.schema(fields)


def _conform(path: pathlib.Path, table: pa.Table, schema: pa.Schema) -> pa.Table:
    """`table` with the columns of `schema`, in its order: a column of `ADDED` that the part
    lacks becomes nulls; any other difference is refused (StoreError)."""
    have = table.schema.names
    missing = [n for n in schema.names if n not in have]
    extra = [n for n in have if n not in schema.names]
    if extra or set(missing) - ADDED:
        raise StoreError(f"{path}: its columns differ from the campaign's "
                         f"(missing {sorted(set(missing) - ADDED)}, extra {sorted(extra)}); left untouched")
    if have == schema.names:
        return table
    return pa.table([table.column(n) if n in have else pa.nulls(table.num_rows, schema.field(n).type)
                     for n in schema.names], schema=schema.with_metadata(table.schema.metadata))


def timing_columns(names: Iterable[str]) -> list[str]:
    """Columns that depend on the machine and the run, not on the key: `time_*`, `worker`."""
    return [c for c in names if c.startswith("time_") or c == "worker"]


def _meta(spec: Spec) -> dict[bytes, bytes]:
    return {META_KEY: json.dumps({"format": FORMAT, "fingerprint": spec.fingerprint(), "spec": spec.name}).encode()}


def read_part(path: pathlib.Path) -> tuple[dict[str, Any], pa.Table]:
    """(metadata, table) of one part; StoreError if it is not one of ours, readable."""
    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - any failure to read means: refuse the file
        raise StoreError(f"{path}: not a readable Parquet file ({exc}); it was left untouched — "
                         "move it away or use another output folder") from exc
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise StoreError(f"{path}: a Parquet file not written by a dcmg campaign (no {META_KEY.decode()} "
                         "metadata); it was left untouched — move it away or use another output folder")
    try:
        meta = json.loads(raw)
    except ValueError as exc:
        raise StoreError(f"{path}: unreadable {META_KEY.decode()} metadata; left untouched") from exc
    if meta.get("format") != FORMAT:
        raise StoreError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}; left untouched")
    return meta, table


def read_folder(folder: pathlib.Path, fingerprint: str | None = None,
                schema: pa.Schema | None = None) -> tuple[str | None, pa.Table | None]:
    """(fingerprint, all rows) of a folder's parts, every file checked (module doc): against
    `fingerprint` and the row `schema` when given (parts without some `ADDED` columns
    read them as null), else against the first file. A missing or empty folder gives
    (None, None)."""
    names = None
    if not folder.is_dir():
        return None, None
    tables, first = [], None
    for path in sorted(folder.glob("*.parquet")):
        meta, table = read_part(path)
        if fingerprint is None:
            fingerprint, first = meta.get("fingerprint"), path
        elif meta.get("fingerprint") != fingerprint:
            origin = f"{first}'s" if first is not None else "this spec's"
            raise StoreError(
                f"{path}: its rows were computed with other settings (fingerprint {meta.get('fingerprint')}, "
                f"{origin} {fingerprint}: generator, designs, modes, scenarios, step or check differ); "
                "left untouched — use another output folder")
        if schema is not None:
            table = _conform(path, table, schema)
        elif names is None:
            names = table.schema.names
        elif table.schema.names != names:
            raise StoreError(f"{path}: its columns differ from the campaign's; left untouched")
        tables.append((path, table))
    if not tables:
        return None, None
    table = pa.concat_tables([t.replace_schema_metadata(None) for _, t in tables])
    seen: dict[tuple, pathlib.Path] = {}
    owners = [p for p, t in tables for _ in range(t.num_rows)]
    for i, key in enumerate(zip(*(table.column(k).to_pylist() for k in KEY))):
        if key in seen:
            raise StoreError(f"key (seed, N, mode) = {key} appears twice ({seen[key]}, {owners[i]}); left untouched")
        seen[key] = owners[i]
    return fingerprint, table


class Store:
    """The rows of one campaign in its output folder: which keys are done, and appending
    new rows in batches (see the module doc). Use as a context manager (holds the lock)."""

    def __init__(self, spec: Spec, batch: int = 16, max_age_s: float = 5.0):
        self.spec = spec
        self.folder = spec.output
        self.schema = schema(spec)
        self.batch = batch
        self.max_age_s = max_age_s
        self.done: set[tuple[int, int, str]] = set()
        self.written = 0
        self._pending: list[dict[str, Any]] = []
        self._oldest = 0.0
        self._lock_fd: int | None = None

    def __enter__(self) -> "Store":
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock_fd = os.open(self.folder / ".lock", os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            os.close(self._lock_fd)
            self._lock_fd = None
            raise StoreError(f"{self.folder}: another campaign is writing this folder") from exc
        try:
            _, table = read_folder(self.folder, self.spec.fingerprint(), self.schema)
            if table is not None:
                self.done = set(zip(*(table.column(k).to_pylist() for k in KEY)))
            for stale in self.folder.glob(".incoming-*.tmp"):
                stale.unlink()  # our own unfinished writes (see the module doc)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.flush()
        finally:
            self.close()

    def close(self) -> None:
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def add(self, row: dict[str, Any]) -> bool:
        """Queue a row; False (and nothing queued) if its key is already done."""
        key = (int(row["seed"]), int(row["n_dgs"]), str(row["mode"]))
        if key in self.done:
            return False
        self.done.add(key)
        if not self._pending:
            self._oldest = time.monotonic()
        self._pending.append({name: row.get(name) for name in self.schema.names})
        if len(self._pending) >= self.batch:
            self.flush()
        return True

    def tick(self) -> None:
        """Flush queued rows older than `max_age_s` (call it while waiting)."""
        if self._pending and time.monotonic() - self._oldest >= self.max_age_s:
            self.flush()

    def flush(self) -> None:
        """Write the queued rows as one new part (atomically, module doc)."""
        if not self._pending:
            return
        table = pa.Table.from_pylist(self._pending, schema=self.schema).replace_schema_metadata(_meta(self.spec))
        name = f"part-{time.strftime('%Y%m%dT%H%M%S')}-{secrets.token_hex(4)}.parquet"
        tmp = self.folder / f".incoming-{name}.tmp"
        pq.write_table(table, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.link(tmp, self.folder / name)
        tmp.unlink()
        dir_fd = os.open(self.folder, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
        self.written += len(self._pending)
        self._pending = []

"""The campaign's rows on disk: one Parquet (or CSV) part per finished batch, merged at the end; resume."""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path
from typing import Any

from flightsw.base.errors import ConfigError

__all__ = ["ResultStore", "write_rows", "read_rows"]


class ResultStore:
    """The rows on disk: one Parquet (or CSV) part per finished batch, merged into cases.parquet/csv.

    Parameters
    ----------
    out_dir : Path
        OUT/<campaign name>.
    fingerprint : str
        The campaign's :func:`rows_fingerprint`.
    fmt : str
        ``parquet`` or ``csv``.
    """

    def __init__(self, out_dir: Path, fingerprint: str, fmt: str) -> None:
        self.out_dir = out_dir
        self.parts = out_dir / "parts"
        self.fmt = fmt
        self.parts.mkdir(parents=True, exist_ok=True)
        meta = out_dir / "campaign.json"
        if meta.exists():
            old = json.loads(meta.read_text()).get("fingerprint")
            if old != fingerprint:
                raise ConfigError(f"{out_dir}: holds results of another campaign (fingerprint {old}, this one "
                                  f"{fingerprint}); use another --out or remove the folder")
        meta.write_text(json.dumps({"fingerprint": fingerprint}))
        self._n = len(list(self.parts.iterdir()))

    def done(self) -> set[tuple[int, str]]:
        """(case_id, controller) of every recorded row.

        Returns
        -------
        set of (int, str)
            The keys of the rows on disk.
        """
        return {(int(r["case_id"]), str(r["controller"])) for r in self.read()}

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Write one part (atomically: a temporary file, then a rename).

        Parameters
        ----------
        rows : list of dict
            Rows of :func:`hil.campaign.rows.case_row`.
        """
        self._n += 1
        # Unique across runs and processes, and in write order when sorted (a resume never overwrites).
        path = self.parts / f"part-{time.time_ns():020d}-{os.getpid()}-{self._n:06d}.{self.fmt}"
        tmp = path.with_suffix(".tmp")
        write_rows(rows, tmp, self.fmt)
        tmp.rename(path)

    def read(self) -> list[dict[str, Any]]:
        """Every row of every part, the last of duplicates kept, sorted by case and controller.

        Returns
        -------
        list of dict
            The rows.
        """
        by_key: dict[tuple[int, str], dict[str, Any]] = {}
        for f in sorted(self.parts.glob(f"*.{self.fmt}")):
            for r in read_rows(f, self.fmt):
                by_key[(int(r["case_id"]), str(r["controller"]))] = r
        return [by_key[k] for k in sorted(by_key)]

    def merge(self, case_limit: int) -> Path:
        """Write cases.parquet / cases.csv of the cases below ``case_limit``.

        Parameters
        ----------
        case_limit : int
            The campaign's number of cases.

        Returns
        -------
        Path
            The file.
        """
        path = self.out_dir / f"cases.{self.fmt}"
        tmp = path.with_suffix(".tmp")
        write_rows([r for r in self.read() if r["case_id"] < case_limit], tmp, self.fmt)
        tmp.rename(path)
        return path


def write_rows(rows: list[dict[str, Any]], path: Path, fmt: str) -> None:
    """Write rows to one Parquet or CSV file.

    Parameters
    ----------
    rows : list of dict
        The rows (all with the same keys).
    path : Path
        The file.
    fmt : str
        ``parquet`` (pyarrow) or ``csv``.

    Returns
    -------
    None
    """
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        pq.write_table(pa.Table.from_pylist(rows), path)
        return
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["case_id"])
        writer.writeheader()
        writer.writerows(rows)


def read_rows(path: Path, fmt: str) -> list[dict[str, Any]]:
    """Read the rows of one Parquet or CSV file; a CSV's values get back their types.

    Parameters
    ----------
    path : Path
        The file.
    fmt : str
        ``parquet`` or ``csv``.

    Returns
    -------
    list of dict
        The rows.
    """
    if fmt == "parquet":
        import pyarrow.parquet as pq
        return pq.read_table(path).to_pylist()
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        conv: dict[str, Any] = {}
        for k, v in r.items():
            if k in ("controller", "verdict", "error", "digest", "worker", "rerun", "flight_log_digest"):
                conv[k] = v
            elif v in ("True", "False"):
                conv[k] = v == "True"
            elif k == "case_id":
                conv[k] = int(v)
            else:
                conv[k] = float(v)
        out.append(conv)
    return out

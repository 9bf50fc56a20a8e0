"""Where a scale's results live, and what counts as done.

    benchmarks/results/suite-<scale>/
      runs/<cell-id>/        the recipe run: config.yaml, checkpoints, logs, snapshots, cell.log (git-ignored)
      cells/<cell-id>/       the compact result, meant to be committed: cell.json, config.yaml, summary.json,
                             final_embeddings.{pt,json}, initial_embeddings.{pt,json} (P2R-ENS: the untrained
                             population's test episodes), logs/scalars/*.csv
      matches/<match-id>.json  one match's counts (committed)
      failures/<id>.json     why a cell or match did not finish in the last invocation (cleared on success)
      *.csv, *.png, REPORT.md  the products

A cell is done when ``cells/<id>/cell.json`` says so for the same config hash; it is written last, into a
temporary directory renamed into place, so a kill leaves either the whole compact result or none. A committed
cell is therefore done on a fresh clone. Snapshots stay in ``runs/`` (a Pommerman population's weights are
several MB each); a match whose run directory is gone re-trains its cells first (the runs are deterministic).
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "results"
GITIGNORE = "runs/\n*.tmp\n.lock\n"


def write_json(path: Path, data) -> None:
    """Atomically: a reader sees the old file or the whole new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=float))
    os.replace(tmp, path)


def read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


class Store:
    def __init__(self, root: Path):
        self.root = Path(root)
        self.runs, self.cells, self.matches = self.root / "runs", self.root / "cells", self.root / "matches"
        self.failures = self.root / "failures"

    @classmethod
    def for_scale(cls, scale: str, results: Path | None = None) -> "Store":
        return cls(Path(results or RESULTS) / f"suite-{scale}")

    def ensure(self) -> None:
        for d in (self.runs, self.cells, self.matches):
            d.mkdir(parents=True, exist_ok=True)
        ignore = self.root / ".gitignore"  # run directories (checkpoints, snapshots) never reach git
        if not ignore.exists() or ignore.read_text() != GITIGNORE:
            ignore.write_text(GITIGNORE)

    # ----- cells ------------------------------------------------------------------------------------
    def run_dir(self, cell_id: str) -> Path:
        return self.runs / cell_id

    def cell_dir(self, cell_id: str) -> Path:
        return self.cells / cell_id

    def cell_record(self, cell_id: str) -> dict | None:
        return read_json(self.cell_dir(cell_id) / "cell.json")

    def cell_done(self, cell) -> bool:
        record = self.cell_record(cell.id)
        return bool(record) and record.get("status") == "done" and record.get("hash") == cell.hash

    def publish_cell(self, cell_id: str, staging: Path) -> None:
        """Move a complete compact result into place (replacing an older one of the same id)."""
        target = self.cell_dir(cell_id)
        if target.exists():
            old = target.with_name(f"{target.name}.old.{os.getpid()}.tmp")
            os.replace(target, old)
            os.replace(staging, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, target)

    @contextlib.contextmanager
    def locked(self):
        """Hold the store for one invocation: two suites training the same cells into the same run directories
        would interleave their checkpoints and logs. A second invocation fails at once, naming the holder."""
        import fcntl

        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / ".lock"
        with open(path, "a+") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "unknown"
                raise ValueError(f"another suite invocation holds {self.root} (pid {holder}); wait for it to end or "
                                 "stop it, then run this command again") from None
            handle.seek(0)
            handle.truncate()
            handle.write(str(os.getpid()))
            handle.flush()
            try:
                yield self
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def siblings(self) -> list["Store"]:
        """The other scales' stores beside this one (``suite-*``)."""
        return [Store(p) for p in sorted(self.root.parent.glob("suite-*")) if p.is_dir() and p != self.root]

    def adopt(self, cells, matches=()) -> list[str]:
        """Take in what another scale already finished with the same config: a cell is its config, whichever scale
        ran it (``full`` repeats ``quick``'s cells at the same frames). The compact result and a local run directory
        (snapshots, for matches) are copied, so neither store can change the other's files. Returns the ids adopted."""
        adopted = []
        for sibling in self.siblings():
            for cell in cells:
                if self.cell_done(cell) or not sibling.cell_done(cell):
                    continue
                staging = self.cells / f"{cell.id}.adopt.{os.getpid()}.tmp"
                shutil.rmtree(staging, ignore_errors=True)
                shutil.copytree(sibling.cell_dir(cell.id), staging)
                self.publish_cell(cell.id, staging)
                run = sibling.run_dir(cell.id)
                if (run / "snapshots").is_dir() and not self.run_dir(cell.id).exists():
                    shutil.copytree(run, self.run_dir(cell.id))
                adopted.append(cell.id)
            for match in matches:
                if not self.match_done(match) and sibling.match_done(match):
                    write_json(self.match_path(match.id), sibling.match_record(match.id))
                    adopted.append(match.id)
        return adopted

    # ----- matches ----------------------------------------------------------------------------------
    def match_path(self, match_id: str) -> Path:
        return self.matches / f"{match_id}.json"

    def match_record(self, match_id: str) -> dict | None:
        return read_json(self.match_path(match_id))

    def match_done(self, match) -> bool:
        record = self.match_record(match.id)
        return bool(record) and record.get("status") == "done"

    # ----- failures ---------------------------------------------------------------------------------
    def record_failure(self, job_id: str, kind: str, error: str) -> None:
        write_json(self.failures / f"{job_id}.json", {"id": job_id, "kind": kind, "error": error})

    def clear_failure(self, job_id: str) -> None:
        (self.failures / f"{job_id}.json").unlink(missing_ok=True)

    def failure(self, job_id: str) -> dict | None:
        return read_json(self.failures / f"{job_id}.json")

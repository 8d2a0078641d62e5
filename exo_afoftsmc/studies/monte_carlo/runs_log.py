"""``runs.csv`` while a study runs, and reading a study back to resume it.

Each draw's rows are appended to ``runs.csv`` and flushed as its runs finish, so an interrupted
study keeps every draw it finished; the finished study rewrites the file in draw order
(:func:`~exo_afoftsmc.studies.monte_carlo.report.write_outputs`): the same bytes as a study never
interrupted. ``study.json`` beside it holds the study's definition, which ``--resume DIR`` reads."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence, TextIO

from exo_afoftsmc.studies.monte_carlo.study import Study, UsageError
from exo_afoftsmc.studies.monte_carlo.tables import csv_cell, without_wall

STUDY_FILE = "study.json"
RUNS_FILE = "runs.csv"


def study_record(study: Study, draws: tuple[int, int], sweep: bool, figures: bool
                 ) -> dict[str, Any]:
    """What ``study.json`` holds: everything that defines the study's results."""
    return {"seed": study.seed, "n": study.n, "duration": study.duration,
            "fixed": {part: dict(values) for part, values in study.fixed.items()},
            "gait_files": list(study.gait_files), "controllers": list(study.controllers),
            "draws": list(draws), "sweep": sweep, "figures": figures}


def write_study(out: Path, record: Mapping[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / STUDY_FILE).write_text(json.dumps(record, indent=1) + "\n")


def read_study(out: Path) -> dict[str, Any]:
    """The record of the study in ``out``; a UsageError that says what is wrong otherwise."""
    path = out / STUDY_FILE
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"--resume {out}: no {STUDY_FILE} there (not a study's output "
                         "directory, or one from before --resume existed)") from None
    except (OSError, ValueError) as exc:
        raise UsageError(f"--resume {out}: cannot read {STUDY_FILE} ({exc})") from None
    missing = sorted({"seed", "n", "duration", "fixed", "gait_files", "controllers", "draws",
                      "sweep", "figures"} - set(record))
    if missing:
        raise UsageError(f"--resume {out}: {STUDY_FILE} lacks {', '.join(missing)}")
    return record


def study_from_record(record: Mapping[str, Any]) -> Study:
    return Study(seed=int(record["seed"]), n=int(record["n"]), duration=float(record["duration"]),
                 fixed={part: dict(values) for part, values in record["fixed"].items()},
                 gait_files=tuple(record["gait_files"]), controllers=tuple(record["controllers"]))


def _value(text: str) -> Any:
    """A cell of runs.csv as the row held it: int, float (repr round-trips) or str."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_finished(path: Path, controllers: Sequence[str], draws: range
                  ) -> dict[int, list[dict[str, Any]]]:
    """The draws of ``draws`` whose every controller has a row in ``path`` (a runs.csv the study
    was appending to, perhaps cut short mid-line), with their rows; nothing if there is no file."""
    if not path.is_file():
        return {}
    text = path.read_text()
    if not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    by_draw: dict[int, dict[str, dict[str, Any]]] = {}
    for raw in csv.DictReader(text.splitlines()):
        if None in raw or None in raw.values():
            continue
        row = {k: _value(v) for k, v in raw.items()}
        row["wall"] = math.nan
        if isinstance(row.get("draw"), int) and row["draw"] in draws:
            by_draw.setdefault(row["draw"], {})[str(row["controller"])] = row
    return {i: [rows[c] for c in controllers] for i, rows in sorted(by_draw.items())
            if all(c in rows for c in controllers)}


class RunsLog:
    """``runs.csv`` appended to as draws finish (header from the first row)."""

    def __init__(self, path: Path, finished: Mapping[int, Sequence[Mapping[str, Any]]]) -> None:
        self.path = path
        self._fh: TextIO = open(path, "w", newline="")
        self._writer: csv.DictWriter | None = None
        for index in sorted(finished):
            self.append(index, finished[index])

    def append(self, index: int, rows: Sequence[Mapping[str, Any]]) -> None:
        plain = without_wall(rows)
        if not plain:
            return
        if self._writer is None:
            self._writer = csv.DictWriter(self._fh, fieldnames=list(plain[0]), lineterminator="\n")
            self._writer.writeheader()
        for row in plain:
            self._writer.writerow({k: csv_cell(v) for k, v in row.items()})
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()

"""The analysis table in Apache Parquet: its columns, the part files a run commits, the final file.

One file per log, `OUT/<log stem>.parquet`, one row per analysed frame; the log, the models and
the settings are JSON in the file's metadata under `pilotnet.analysis` (`read_metadata`). While a
run is under way each finished part is its own file in `OUT/<log name>.parts/`, written to a
temporary name and renamed; when every part is there they are joined into the final file (one row
group per part, again through a temporary) and the part folder is removed.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pilotnet.analysis.compute import COMPARE_PREFIX, float_columns
from pilotnet.analysis.job import Job, Part
from pilotnet.atomic import write_atomically
from pilotnet.errors import PilotNetError

META_KEY = b"pilotnet.analysis"
DIGEST_KEY = b"pilotnet.analysis.key"
PART_KEY = b"pilotnet.analysis.part"

DESCRIPTIONS = {
    "log": "the log's file name",
    "frame": "frame number in the log (0-based)",
    "timestamp_ns": "the frame's log time, ns",
    "error": "why the frame could not be read; null when it was",
    "steering_driver": "the driver's steering aligned to the frame, 1/r in 1/m (positive left); NaN where the log has none",
    "steering_model": "the model's output, 1/r in 1/m (positive left)",
    "steering_error": "steering_model - steering_driver, 1/m",
    "mask_mean": "mean of the VisualBackProp mask over the ROI (0..1)",
    "centroid_x": "mask-weighted mean x, fraction of the ROI width (0 left .. 1 right)",
    "centroid_y": "mask-weighted mean y, fraction of the ROI height (0 top .. 1 bottom)",
    "spread_x": "mask-weighted standard deviation of x, fraction of the ROI width",
    "spread_y": "mask-weighted standard deviation of y, fraction of the ROI height",
    "share_": "share of the mask's mass in this cell of the ROI grid (by pixel centre)",
    "stability": "Pearson correlation of the mask with the previous analysed frame's; NaN at the log's first frame or next to an unreadable one",
    "deletion_area": "deletion area in mask order (pilotnet.explain.deletion; small = the mask ranks what steers first)",
    "insertion_area": "insertion area in mask order (large = good)",
    "models_output_difference": "compare_steering_model - steering_model, 1/m",
    "models_mask_correlation": "Pearson correlation of the two models' masks",
    "models_mask_mean_abs_difference": "mean |mask - compare mask| over the ROI",
}


def describe(name: str) -> str:
    """What column `name` holds (a `compare_` column: the same for the second model)."""
    base = name.removeprefix(COMPARE_PREFIX)
    text = DESCRIPTIONS["share_"] if base.startswith("share_") else DESCRIPTIONS.get(base, "")
    return f"{text} (the --compare model)" if name != base else text


def schema(job: Job, log_index: int) -> pa.Schema:
    """The table's columns and the metadata that says what they come from."""
    fields = [
        pa.field("log", pa.dictionary(pa.int32(), pa.string())),
        pa.field("frame", pa.int64()),
        pa.field("timestamp_ns", pa.int64()),
        pa.field("error", pa.string()),
    ]
    fields += [
        pa.field(n, pa.float64()) for n in float_columns(job.settings, job.compare is not None)
    ]
    fields = [f.with_metadata({"description": describe(f.name)}) for f in fields]
    return pa.schema(fields, metadata=_metadata(job, log_index))


def _metadata(job: Job, log_index: int) -> dict[bytes, bytes]:
    from dataclasses import asdict

    meta = {
        "format": "pilotnet-analysis",
        "log": job.logs[log_index].to_dict(),
        "model": job.model.to_dict(),
        "compare": job.compare.to_dict() if job.compare else None,
        "settings": asdict(job.settings),
        "device": job.device,
        "key": job.key(log_index),
    }
    return {META_KEY: json.dumps(meta).encode(), DIGEST_KEY: job.key_digest(log_index).encode()}


def to_table(job: Job, part: Part, columns: dict) -> pa.Table:
    """A part's columns (from `analyse_part`) as an Arrow table with the job's schema."""
    sch = schema(job, part.log)
    n = len(columns["frame"])
    arrays = []
    for f in sch:
        if f.name == "log":
            arrays.append(
                pa.DictionaryArray.from_arrays(np.zeros(n, np.int32), [job.logs[part.log].name])
            )
        elif f.name == "error":
            arrays.append(pa.array([e or None for e in columns["error"]], pa.string()))
        else:
            arrays.append(pa.array(np.asarray(columns[f.name]), f.type))
    meta = dict(sch.metadata)
    meta[PART_KEY] = json.dumps(
        {"number": part.number, "first": part.first, "stop": part.stop}
    ).encode()
    return pa.Table.from_arrays(arrays, schema=sch.with_metadata(meta))


def final_path(out: Path, job: Job, log_index: int) -> Path:
    return out / f"{job.logs[log_index].name}.parquet"


def parts_folder(out: Path, job: Job, log_index: int) -> Path:
    return out / f"{job.logs[log_index].name}.parts"


def part_path(out: Path, job: Job, part: Part) -> Path:
    return parts_folder(out, job, part.log) / f"part-{part.number:05d}.parquet"


def write_part(out: Path, job: Job, part: Part, table: pa.Table) -> Path:
    """Commit one finished part: a temporary file in the part folder, renamed onto its name."""
    path = part_path(out, job, part)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomically(path, lambda tmp: pq.write_table(table, tmp))


def finished_part(out: Path, job: Job, part: Part) -> bool:
    """Whether the part's file is there, readable, and made with the same key and rows."""
    path = part_path(out, job, part)
    if not path.exists():
        return False
    try:
        meta = pq.read_schema(path).metadata or {}
        rows = pq.read_metadata(path).num_rows
    except (OSError, pa.ArrowInvalid):
        return False  # a part that does not read is computed again
    want = json.dumps({"number": part.number, "first": part.first, "stop": part.stop}).encode()
    return (
        meta.get(DIGEST_KEY) == job.key_digest(part.log).encode()
        and meta.get(PART_KEY) == want
        and rows == part.stop - part.first
    )


def stale_parts(out: Path, job: Job, log_index: int) -> bool:
    """Whether the part folder holds parts made with other settings; they are removed."""
    folder = parts_folder(out, job, log_index)
    if not folder.is_dir():
        return False
    digest = job.key_digest(log_index).encode()
    stale = False
    for p in sorted(folder.glob("part-*.parquet")):
        try:
            same = (pq.read_schema(p).metadata or {}).get(DIGEST_KEY) == digest
        except (OSError, pa.ArrowInvalid):
            same = False
        if not same:
            p.unlink()
            stale = True
    return stale


def join_parts(out: Path, job: Job, log_index: int) -> Path:
    """Join a log's finished parts into its final file (one row group each), then drop the folder."""
    target = final_path(out, job, log_index)
    sch = schema(job, log_index)

    def write(tmp: Path) -> None:
        with pq.ParquetWriter(tmp, sch) as w:
            for part in job.parts(log_index):
                t = pq.read_table(part_path(out, job, part))
                w.write_table(t.replace_schema_metadata(sch.metadata))

    if not job.parts(log_index):  # a log with no frames analysed still gets its (empty) table
        write_atomically(target, lambda tmp: pq.write_table(sch.empty_table(), tmp))
    else:
        write_atomically(target, write)
    shutil.rmtree(parts_folder(out, job, log_index), ignore_errors=True)
    return target


def read_metadata(path: str | Path) -> dict:
    """The analysis metadata of a table (log, model, compare, settings, key)."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowInvalid) as e:
        raise PilotNetError(
            f"{path}: not a Parquet file ({str(e).splitlines()[0][:120]})"
        ) from None
    if META_KEY not in meta:
        raise PilotNetError(
            f"{path}: not a pilotnet analysis table (no {META_KEY.decode()} metadata)"
        )
    return json.loads(meta[META_KEY])


def existing_table(out: Path, job: Job, log_index: int) -> str:
    """'' when there is no final table yet, 'same' when it was made with the same key, else why not."""
    path = final_path(out, job, log_index)
    if not path.exists():
        return ""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowInvalid):
        return "it is not a readable Parquet file"
    if meta.get(DIGEST_KEY) == job.key_digest(log_index).encode():
        return "same"
    if META_KEY not in meta:
        return "it is not a pilotnet analysis table"
    return (
        "it was analysed with other settings, model or log ("
        + _difference(json.loads(meta[META_KEY])["key"], job.key(log_index))
        + ")"
    )


def _difference(old: dict, new: dict, where: str = "") -> str:
    """The first few keys whose values differ between two keys, as 'settings.every 1 -> 2'."""
    diffs = []
    for k in sorted(set(old) | set(new)):
        a, b, name = old.get(k), new.get(k), f"{where}{k}"
        if isinstance(a, dict) and isinstance(b, dict):
            sub = _difference(a, b, name + ".")
            if sub:
                diffs.append(sub)
        elif a != b:
            diffs.append(f"{name} {_short(a)} -> {_short(b)}")
    return ", ".join(diffs[:3])


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 20 else s[:12] + "..."

"""Turn driving data that is not MCAP into recordings: a Udacity-simulator folder, a video, images.

Every importer writes through `RecordingWriter` (temporary file, rename, no overwrite unless
asked), keeps source JPEG/PNG bytes as they are where it can, and records its source and
assumptions in the log's metadata.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pilotnet.errors import RecordingError
from pilotnet.logs.format import sniff_image_format
from pilotnet.logs.vehicle import UDACITY_SIM_MAX_ANGLE_RAD, Vehicle, road_wheel_to_inverse_radius
from pilotnet.logs.writer import RecordingWriter, encode_image
from pilotnet.model.roi import Roi

MPH_TO_MPS = 0.44704
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".webp", ".bmp", ".tif", ".tiff"}
_UDACITY_NAME = re.compile(r"(\d{4})_(\d{2})_(\d{2})_(\d{2})_(\d{2})_(\d{2})_(\d{3})")
# The side cameras' lateral offset is not published by the simulator; what practice uses instead
# is a fixed correction of the normalised steering command for the side views.
UDACITY_SIDE_NOTE = (
    "lateral offset not published by the simulator; Behavioral-Cloning practice steers the left "
    "view 0.2 (normalised command, 5 degrees) more to the right and the right view 0.2 more to the left"
)


@dataclass
class ImportReport:
    """What an import wrote and what it had to assume or skip."""

    path: Path
    frames: int
    camera_topic: str
    steering_samples: int = 0
    notes: list[str] = field(default_factory=list)
    more: list[ImportReport] = field(default_factory=list)  # further recordings of one import


# --- Udacity simulator -------------------------------------------------------------------------


def _base_name(path_text: str) -> str:
    """The file name of a Windows or POSIX path: what follows the last backslash or slash."""
    return re.split(r"[\\/]", path_text.strip())[-1]


def udacity_timestamp_ns(name: str) -> int | None:
    """center_2018_07_16_17_11_43_382.jpg -> ns since the epoch (UTC; the recorder's local time)."""
    m = _UDACITY_NAME.search(name)
    if not m:
        return None
    y, mo, d, h, mi, s, ms = (int(g) for g in m.groups())
    t = _dt.datetime(y, mo, d, h, mi, s, tzinfo=_dt.timezone.utc)
    return int(t.timestamp()) * 1_000_000_000 + ms * 1_000_000


def udacity_steering_to_inverse_radius(command: float, vehicle: Vehicle) -> float:
    """Simulator steering command in -1..1 (positive turns right) -> 1/r (1/m, positive left)."""
    return float(
        road_wheel_to_inverse_radius(-command * UDACITY_SIM_MAX_ANGLE_RAD, vehicle.wheelbase_m)
    )


def _read_udacity_rows(csv_path: Path) -> list[list[str]]:
    try:
        with open(csv_path, newline="", encoding="utf-8-sig") as f:
            rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    except OSError as e:
        raise RecordingError(f"{csv_path}: cannot read ({e.strerror})") from None
    if rows and rows[0][0].strip().lower() == "center":
        rows = rows[1:]  # some simulator versions write a header line
    bad = next((i for i, r in enumerate(rows) if len(r) < 7), None)
    if bad is not None:
        raise RecordingError(
            f"{csv_path}: line {bad + 1} has {len(rows[bad])} columns, expected 7 (center,left,right,steering,throttle,brake,speed)"
        )
    return rows


# A forward gap this long between two rows is a new session too (the recorder was stopped).
UDACITY_SESSION_GAP_S = 600.0


def _udacity_paths(folder: Path) -> tuple[Path, Path]:
    csv_path, img_dir = folder / "driving_log.csv", folder / "IMG"
    if not csv_path.is_file():
        raise RecordingError(
            f"{folder}: no driving_log.csv (a Udacity-simulator folder has driving_log.csv and IMG/)"
        )
    if not img_dir.is_dir():
        raise RecordingError(f"{folder}: no IMG/ folder next to driving_log.csv")
    return csv_path, img_dir


def _udacity_cameras(side_cameras: bool) -> dict[str, str]:
    cameras = {"center": "/camera/center/image"}
    if side_cameras:
        cameras.update(left="/camera/left/image", right="/camera/right/image")
    return cameras


def _udacity_metadata(cameras: dict[str, str]) -> dict:
    side_info = {"lateral_offset_m": None, "note": UDACITY_SIDE_NOTE}
    return {
        "cameras": {
            topic: {"side": side, **({} if side == "center" else side_info)}
            for side, topic in cameras.items()
        },
        "steering_convention": "positive 1/r turns left (the simulator's command is positive right)",
        "license": "none stated: evaluation and tests only, never ship this recording",
    }


@dataclass
class UdacityRow:
    """One row of driving_log.csv whose centre image exists, with its time."""

    files: list[Path]  # center, left, right
    t_ns: int
    command: float
    throttle: float
    brake: float
    speed_mph: float


def _udacity_rows(
    rows: list[list[str]], csv_path: Path, img_dir: Path, fallback_fps: float
) -> tuple[list[UdacityRow], int]:
    """(rows whose centre image exists, count of rows without it); times from the file names,
    `fallback_fps` after the previous row where a name has none."""
    out: list[UdacityRow] = []
    missing = 0
    for k, row in enumerate(rows):
        names = [_base_name(c) for c in row[:3]]
        files = [img_dir / n for n in names]
        if not files[0].is_file():
            missing += 1
            continue
        t = udacity_timestamp_ns(names[0])
        if t is None:
            t = out[-1].t_ns + int(1e9 / fallback_fps) if out else 0
        try:
            values = [float(v) for v in row[3:7]]
        except ValueError:
            raise RecordingError(f"{csv_path}: line {k + 1} is not numeric") from None
        out.append(UdacityRow(files, t, *values))
    return out, missing


def udacity_sessions(times_ns: list[int], gap_s: float = UDACITY_SESSION_GAP_S) -> list[range]:
    """Row ranges of the sessions in one log: a new session where time runs backwards or jumps
    forward by more than `gap_s` (two drives appended to one driving_log.csv)."""
    starts = [0]
    for i in range(1, len(times_ns)):
        step = times_ns[i] - times_ns[i - 1]
        if step < 0 or step > gap_s * 1e9:
            starts.append(i)
    ends = starts[1:] + [len(times_ns)]
    return [range(a, b) for a, b in zip(starts, ends, strict=True)]


def _session_paths(out: Path, n: int) -> list[Path]:
    """`out` for one session; NAME-1.mcap, NAME-2.mcap, ... beside it for several."""
    if n == 1:
        return [out]
    return [out.with_name(f"{out.stem}-{k + 1}{out.suffix or '.mcap'}") for k in range(n)]


def _write_udacity_session(
    out: Path,
    rows: list[UdacityRow],
    overwrite: bool,
    cameras: dict[str, str],
    vehicle: Vehicle,
    source: str,
    metadata: dict,
) -> int:
    """One session's rows as a recording; returns the frames written."""
    last_t = -1
    with RecordingWriter(
        out,
        overwrite,
        camera_topic=cameras["center"],
        vehicle=vehicle,
        roi=Roi(0.0, 0.375, 1.0, 0.45),  # 320x160 frames: below the horizon, above the bonnet
        source=source,
        metadata=metadata,
    ) as w:
        for row in rows:
            t = max(row.t_ns, last_t + 1)  # strictly increasing where two names share a millisecond
            last_t = t
            angle = -row.command * UDACITY_SIM_MAX_ANGLE_RAD
            w.add_frame(
                t,
                row.files[0].read_bytes(),
                udacity_steering_to_inverse_radius(row.command, vehicle),
                road_wheel_angle=angle,
                speed=row.speed_mph * MPH_TO_MPS,
            )
            for side, f in zip(("left", "right"), row.files[1:], strict=True):
                if side in cameras and f.is_file():
                    w.add_image(cameras[side], t, f.read_bytes(), frame_id=f"camera_{side}")
            controls = {
                "steering_command": row.command,
                "throttle": row.throttle,
                "brake": row.brake,
                "speed_mph": row.speed_mph,
            }
            w.add_json("/vehicle/controls", t, controls, schema_name="udacity.Controls")
    return len(rows)


def _fmt_time(t_ns: int) -> str:
    t = _dt.datetime.fromtimestamp(t_ns / 1e9, _dt.timezone.utc)
    return t.strftime("%Y-%m-%d %H:%M:%S")


def import_udacity(
    folder: str | os.PathLike,
    out: str | os.PathLike,
    *,
    overwrite: bool = False,
    side_cameras: bool = True,
    limit: int | None = None,
    vehicle: Vehicle | None = None,
    fallback_fps: float = 15.0,
) -> ImportReport:
    """A simulator folder (driving_log.csv + IMG/) -> recording with the centre camera on
    /camera/center/image, the side cameras on /camera/left/image and /camera/right/image, steering
    as 1/r, throttle/brake/speed on /vehicle/controls. `limit` keeps the first rows only.

    A log holding several sessions (time runs backwards, or stops for longer than
    UDACITY_SESSION_GAP_S) becomes one recording per session, NAME-1.mcap, NAME-2.mcap, ...: the
    report is the first one's, with the others in `report.more` and a note saying so."""
    folder, out = Path(folder), Path(out)
    csv_path, img_dir = _udacity_paths(folder)
    rows = _read_udacity_rows(csv_path)[:limit]
    if not rows:
        raise RecordingError(f"{csv_path}: no rows")
    found, missing = _udacity_rows(rows, csv_path, img_dir, fallback_fps)
    if not found:
        raise RecordingError(f"{csv_path}: none of the {len(rows)} centre images is in {img_dir}")
    vehicle = vehicle or Vehicle(
        name="Udacity simulator car (wheelbase not published, Lincoln MKZ assumed)"
    )
    notes: list[str] = [
        "steering: simulator command -1..1 (positive right) x 25 deg = road-wheel angle, sign flipped "
        f"to positive-left, 1/r = tan(angle) / {vehicle.wheelbase_m:g} m",
        "timestamps from the image file names (recorder's local clock, read as UTC)",
    ]
    sessions = udacity_sessions([r.t_ns for r in found])
    paths = _session_paths(out, len(sessions))
    for p in paths:  # all refused before any is written: no half-imported log
        if p.exists() and not overwrite:
            raise RecordingError(f"{p}: already exists (pass --overwrite to replace it)")
    cameras = _udacity_cameras(side_cameras)
    meta = _udacity_metadata(cameras)
    source = f"Udacity simulator folder {folder.resolve()}"
    reports = []
    for k, (sess, path) in enumerate(zip(sessions, paths, strict=True)):
        part = [found[i] for i in sess]
        m = meta if len(sessions) == 1 else {**meta, "session": f"{k + 1} of {len(sessions)}"}
        n = _write_udacity_session(path, part, overwrite, cameras, vehicle, source, m)
        reports.append(ImportReport(path, n, cameras["center"], n))
    if len(sessions) > 1:
        parts = ", ".join(
            f"{p.name} ({_fmt_time(found[s[0]].t_ns)}, {len(s)} frames)"
            for s, p in zip(sessions, paths, strict=True)
        )
        notes.append(
            f"{csv_path}: {len(sessions)} sessions (time runs backwards or stops for over "
            f"{UDACITY_SESSION_GAP_S:g} s between rows), one recording each: {parts}"
        )
    if missing:
        notes.append(f"{missing} rows skipped: centre image missing from {img_dir}")
    first = reports[0]
    first.notes, first.more = notes, reports[1:]
    return first


# --- steering CSV (video and image imports) ----------------------------------------------------

_CSV_STEERING_COLUMNS = {
    "inverse_turning_radius": "1/m",
    "curvature": "1/m",
    "road_wheel_angle": "road_wheel_rad",
    "steering_wheel_angle": "steering_wheel_rad",
}


@dataclass
class SteeringTable:
    """Rows of a steering CSV: times (ns, or None where rows give frame numbers), frame numbers, 1/r."""

    times_ns: list[int | None]
    frames: list[int | None]
    inverse_radius: list[float]
    description: str


def read_steering_csv(
    path: str | os.PathLike, vehicle: Vehicle, steering_unit: str | None = None
) -> SteeringTable:
    """A CSV with a header: a time column (`timestamp_ns`, `time_s` or `t`) and/or `frame`, and a
    steering column (`inverse_turning_radius`/`curvature` 1/m, `road_wheel_angle` or
    `steering_wheel_angle` rad, or `steering` in `steering_unit`)."""
    from pilotnet.logs.steering import UNIT_QUANTITY, to_inverse_radius

    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            cols = [c.strip() for c in (reader.fieldnames or [])]
            rows = [{k.strip(): (v or "").strip() for k, v in r.items() if k} for r in reader]
    except OSError as e:
        raise RecordingError(f"{path}: cannot read ({e.strerror})") from None
    col = next((c for c in _CSV_STEERING_COLUMNS if c in cols), None)
    unit = _CSV_STEERING_COLUMNS.get(col or "")
    if col is None and "steering" in cols:
        col, unit = "steering", steering_unit or "1/m"
    if col is None:
        raise RecordingError(
            f"{path}: no steering column (inverse_turning_radius, curvature, road_wheel_angle, steering_wheel_angle or steering); columns: {', '.join(cols)}"
        )
    assert unit is not None  # every steering column has a unit, "steering" the one given
    tcol = next((c for c in ("timestamp_ns", "time_s", "t") if c in cols), None)
    if tcol is None and "frame" not in cols:
        raise RecordingError(
            f"{path}: needs a time column (timestamp_ns or time_s) or a frame column"
        )
    times, frames, values = [], [], []
    for n, r in enumerate(rows, start=2):
        try:
            t = None
            if tcol == "timestamp_ns":
                t = int(float(r[tcol]))
            elif tcol is not None:
                t = int(round(float(r[tcol]) * 1e9))
            fr = int(r["frame"]) if "frame" in cols and r.get("frame") not in ("", None) else None
            v = to_inverse_radius(float(r[col]), unit, vehicle)
        except (ValueError, KeyError) as e:
            raise RecordingError(f"{path}: line {n} is not numeric ({e})") from None
        times.append(t)
        frames.append(fr)
        values.append(v)
    return SteeringTable(
        times, frames, values, f"{path.name}: column {col} as {UNIT_QUANTITY[unit]}"
    )


def _write_steering(w: RecordingWriter, table: SteeringTable | None, frame_times: list[int]) -> int:
    if table is None:
        return 0
    n = 0
    for t, fr, v in zip(table.times_ns, table.frames, table.inverse_radius, strict=True):
        if t is None:
            if fr is None or not 0 <= fr < len(frame_times):
                continue
            t = frame_times[fr]
        w.add_steering(t, v)
        n += 1
    return n


def _frame_times_from_table(table: SteeringTable | None, count: int) -> dict[int, int]:
    """Frame numbers the CSV gives a time for: those frames take that time."""
    if table is None:
        return {}
    return {
        fr: t
        for t, fr in zip(table.times_ns, table.frames, strict=True)
        if fr is not None and t is not None and 0 <= fr < count
    }


def _resize(rgb: np.ndarray, max_width: int | None) -> np.ndarray:
    if not max_width or rgb.shape[1] <= max_width:
        return rgb
    h = int(round(rgb.shape[0] * max_width / rgb.shape[1]))
    return cv2.resize(rgb, (max_width, h), interpolation=cv2.INTER_AREA)


# --- video -------------------------------------------------------------------------------------


def import_video(
    video: str | os.PathLike,
    out: str | os.PathLike,
    *,
    csv_path: str | os.PathLike | None = None,
    steering_unit: str | None = None,
    overwrite: bool = False,
    fps: float | None = None,
    max_width: int | None = None,
    jpeg_quality: int = 90,
    start_ns: int = 0,
    vehicle: Vehicle | None = None,
    source: str | None = None,
    metadata: dict | None = None,
    roi: Roi | None = None,
) -> ImportReport:
    """A video file (anything OpenCV reads: mp4, avi, ...) -> recording of JPEG frames at the
    video's frame times, with steering from an optional CSV (see `read_steering_csv`)."""
    video = Path(video)
    if not video.is_file():
        raise RecordingError(f"{video}: no such file")
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise RecordingError(f"{video}: OpenCV cannot open it as a video")
    vehicle = vehicle or Vehicle()
    table = read_steering_csv(csv_path, vehicle, steering_unit) if csv_path else None
    rate = fps or cap.get(cv2.CAP_PROP_FPS) or 0.0
    if not rate or not math.isfinite(rate) or rate <= 0:
        cap.release()
        raise RecordingError(f"{video}: the video does not state its frame rate; pass fps")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    given = _frame_times_from_table(table, max(count, 10**9))
    notes = [
        f"frame times: frame number / {rate:g} fps"
        + (" (and times from the CSV where it gives them)" if given else "")
    ]
    if table:
        notes.append(f"steering from {table.description}")
    frame_times: list[int] = []
    try:
        with RecordingWriter(
            out,
            overwrite,
            source=source or f"video {video.name}",
            vehicle=vehicle if table else None,
            jpeg_quality=jpeg_quality,
            metadata=metadata,
            roi=roi,
        ) as w:
            i = 0
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                rgb = _resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), max_width)
                t = given.get(i, start_ns + int(round(i * 1e9 / rate)))
                w.add_frame(t, rgb)
                frame_times.append(t)
                i += 1
            if i == 0:
                raise RecordingError(f"{video}: no frame decodes")
            n_steer = _write_steering(w, table, frame_times)
    finally:
        cap.release()
    return ImportReport(Path(out), len(frame_times), "/camera/image", n_steer, notes)


# --- folder of images ---------------------------------------------------------------------------


def _natural_key(p: Path) -> list:
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", p.name)]


def image_files(folder: Path) -> list[Path]:
    """Image files of a folder in natural order (frame2 before frame10)."""
    return sorted(
        (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
        key=_natural_key,
    )


def import_images(
    folder: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fps: float = 10.0,
    csv_path: str | os.PathLike | None = None,
    steering_unit: str | None = None,
    overwrite: bool = False,
    vehicle: Vehicle | None = None,
    source: str | None = None,
) -> ImportReport:
    """A folder of images (natural name order, `fps` apart) -> recording; JPEG, PNG and WebP bytes
    are stored unchanged, other formats re-encoded as JPEG."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RecordingError(f"{folder}: not a folder")
    files = image_files(folder)
    if not files:
        raise RecordingError(f"{folder}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))})")
    vehicle = vehicle or Vehicle()
    table = read_steering_csv(csv_path, vehicle, steering_unit) if csv_path else None
    given = _frame_times_from_table(table, len(files))
    notes = [f"{len(files)} images in name order, {fps:g} fps apart"]
    frame_times: list[int] = []
    with RecordingWriter(
        out,
        overwrite,
        source=source or f"images in {folder.name}",
        vehicle=vehicle if table else None,
    ) as w:
        for i, f in enumerate(files):
            t = given.get(i, int(round(i * 1e9 / fps)))
            data = f.read_bytes()
            if sniff_image_format(data) is None:
                img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
                if img is None:
                    raise RecordingError(f"{f}: not an image OpenCV can read")
                data = encode_image(img, "jpeg", 95)
            w.add_frame(t, data)
            frame_times.append(t)
        n_steer = _write_steering(w, table, frame_times)
    return ImportReport(Path(out), len(files), "/camera/image", n_steer, notes)


def describe(report: ImportReport) -> Iterable[str]:
    """Lines for the command line: what was written and assumed."""
    for r in [report, *report.more]:
        yield f"wrote {r.path}: {r.frames} frames on {r.camera_topic}, {r.steering_samples} steering samples"
    for n in report.notes:
        yield f"  {n}"

"""What every tab of one explorer shares: the model, the recordings, and the caches of results."""

from __future__ import annotations

import dataclasses
import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from app.analysis import level_names
from app.catalog import RecordingInfo, build_catalog, describe
from app.compare import CompareRequest, compare_store
from app.lrucache import LruCache
from app.shiftview import CurveRequest, CurveStore
from app.state import FrameKey
from app.timeline import TimelineStore
from app.trust import TrustResult, trust_store
from pilotnet.allocator import keep_freed_memory
from pilotnet.explain.shift import ShiftTestResult


@dataclass(frozen=True)
class Shared:
    """The few things a `ClientSession` takes from its server, handed over as one object.

    Every tab reads them and none replaces them: the model is only ever copied (each worker runs
    its own copy), and the two caches are safe to use from many threads.
    """

    model: torch.nn.Module
    model_label: str
    catalog: tuple[RecordingInfo, ...]
    frame_cache: LruCache  # frames already read, analysed and composed, by `FrameKey`
    curve_store: CurveStore[CurveRequest, ShiftTestResult]  # shift-test curves, once for all tabs
    timelines: TimelineStore  # the logs' timelines, read from analysis tables or computed
    level_names: tuple[str, ...] = ()  # VisualBackProp's levels, lowest first: conv1, pool1, ...
    compare: torch.nn.Module | None = None  # `serve --compare`: a second model, side by side
    compare_label: str = ""
    record_dir: Path | None = None  # where live drives are recorded (None: not at all)
    # The Trust tab's checks by frame, computed once for all tabs.
    trust_store: CurveStore[FrameKey, TrustResult] = dataclasses.field(default_factory=trust_store)
    # Model B's shift curves on model A's test images (`--compare`), once for all tabs.
    compare_curves: CurveStore[CompareRequest, np.ndarray] = dataclasses.field(
        default_factory=compare_store
    )

    @classmethod
    def build(
        cls,
        paths: Sequence[str | os.PathLike],
        model: torch.nn.Module,
        model_label: str = "",
        cache_mb: int = 512,
        analysis: Sequence[str | os.PathLike] = (),
        compare: torch.nn.Module | None = None,
        compare_label: str = "",
        record_dir: str | os.PathLike | None = None,
    ) -> Shared:
        """The catalog of `paths` (and of `record_dir`, where live drives are recorded), the model
        in eval mode and empty caches (`cache_mb` for frames)."""
        folder = Path(record_dir).resolve() if record_dir is not None else None
        # A frame's arrays are megabytes each (the decoded frame, the monitor image, the encoder's
        # copy): from the heap, the memory of the frame freed serves the next.
        keep_freed_memory()
        return cls(
            model=model.eval(),
            model_label=model_label,
            catalog=tuple(build_catalog([*paths, *([folder] if folder else [])])),
            frame_cache=LruCache(cache_mb * 10**6),
            curve_store=CurveStore(),
            timelines=TimelineStore(model, [Path(a) for a in analysis], compare),
            compare=compare.eval() if compare is not None else None,
            compare_label=compare_label,
            level_names=level_names(model),
            record_dir=folder,
        )

    def add_recording(self, path: str | os.PathLike) -> tuple[RecordingInfo, ...]:
        """Append a log written while serving (a recorded drive) to the catalog; the new catalog.

        The one change a `Shared` allows: append-only, so every index handed out before (the
        frame cache's keys, the tabs' selections) keeps naming the same recording."""
        info = describe(Path(path))
        with _CATALOG_LOCK:
            object.__setattr__(self, "catalog", (*self.catalog, info))
            return self.catalog


_CATALOG_LOCK = threading.Lock()

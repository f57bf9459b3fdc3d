"""What every tab of one explorer shares: the model, the recordings, and the caches of results."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from app.analysis import level_names
from app.catalog import RecordingInfo, build_catalog
from app.lrucache import LruCache
from app.shiftview import CurveRequest, CurveStore
from app.state import FrameKey
from app.timeline import TimelineStore
from app.trust import TrustResult, trust_store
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
    # The Trust tab's checks by frame, computed once for all tabs.
    trust_store: CurveStore[FrameKey, TrustResult] = dataclasses.field(default_factory=trust_store)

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
    ) -> Shared:
        """The catalog of `paths`, the model in eval mode and empty caches (`cache_mb` for frames)."""
        return cls(
            model=model.eval(),
            model_label=model_label,
            catalog=tuple(build_catalog(paths)),
            frame_cache=LruCache(cache_mb * 10**6),
            curve_store=CurveStore(),
            timelines=TimelineStore(model, [Path(a) for a in analysis], compare),
            compare=compare.eval() if compare is not None else None,
            compare_label=compare_label,
            level_names=level_names(model),
        )

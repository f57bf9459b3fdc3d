"""Closed loop over a random draw of unseen roads: the draw, the spread, where interventions were."""

from __future__ import annotations

import re

import pytest

pytest.importorskip("pilotnet.sim.render")

from app_helpers import Constant  # noqa: E402

from pilotnet.training import simdrives  # noqa: E402
from pilotnet.training.evaluate import results_markdown, spread_markdown  # noqa: E402
from pilotnet.training.simdrives import (  # noqa: E402
    RANDOM_SEED_MIN,
    draw_seeds,
    random_roads,
    road_spread,
)


def test_a_draw_is_above_10000_distinct_and_new_each_time():
    """Seeds above 10,000, no seed twice; two draws without a draw seed differ."""
    a, seed_a = draw_seeds(200)
    b, seed_b = draw_seeds(200)
    assert RANDOM_SEED_MIN > 10_000 and min(a + b) >= RANDOM_SEED_MIN
    assert len(set(a)) == 200 and len(set(b)) == 200
    assert a != b and seed_a != seed_b


def test_a_draw_seed_repeats_the_draw():
    """The draw seed that a draw reports gives the same seeds again."""
    a, used = draw_seeds(50)
    assert draw_seeds(50, used) == (a, used)
    assert draw_seeds(50, used + 1)[0] != a


def road(scenario, seed, elapsed_s, events=(), lighting="sunny"):
    return {
        "scenario": scenario,
        "seed": seed,
        "km": elapsed_s * 10 / 1000,
        "elapsed_s": elapsed_s,
        "interventions": len(events),
        "lighting": lighting,
        "sun_elevation_deg": 30.0,
        "events": [{"s_m": s, "curvature": k, "offset_m": 1.1} for s, k in events],
    }


HAND = [
    road("grass-edge", 20_001, 100.0, [(400.0, 0.02)], lighting="dusk"),  # 1 - 6/100 = 94%
    road("highway-traffic", 20_002, 200.0),  # 100%
    road("mixed-random", 20_003, 300.0, [(120.0, -0.01), (700.0, 0.0)]),  # 1 - 12/300 = 96%
]


def test_the_spread_equals_a_hand_computed_case():
    """Per-road autonomy from each road's own time; the worst road, how many had any
    intervention, how many fell below 98%, and every intervention with its road."""
    sp = road_spread(HAND)
    assert sp["autonomy_per_road"] == [94.0, 100.0, 96.0]
    assert sp["worst_autonomy"] == pytest.approx(94.0)
    assert sp["worst_road"] == {"scenario": "grass-edge", "seed": 20_001}
    assert sp["roads_with_interventions"] == 2 and sp["roads_below_98"] == 2
    where = [
        (e["scenario"], e["seed"], e["s_m"], e["curvature"], e["lighting"])
        for e in sp["interventions"]
    ]
    assert where == [
        ("grass-edge", 20_001, 400.0, 0.02, "dusk"),
        ("mixed-random", 20_003, 120.0, -0.01, "sunny"),
        ("mixed-random", 20_003, 700.0, 0.0, "sunny"),
    ]


def test_random_roads_totals_are_the_sums_of_its_roads(monkeypatch):
    """Over all roads: 3 interventions in 600 s is 1 - 18/600 = 97%; km and time are sums."""
    import numpy as np

    monkeypatch.setattr(
        simdrives, "_drive_roads", lambda jobs, w, p: [(r, np.array([0.5, 1.1])) for r in HAND]
    )
    res = random_roads(Constant(0.0), roads=3, draw_seed=7, progress=False, announce=lambda t: None)
    assert res.interventions == 3 and res.elapsed_s == 600.0
    assert res.autonomy == pytest.approx(97.0)
    assert res.km == pytest.approx(6.0) and res.max_abs_offset_m == pytest.approx(1.1)
    assert res.seeds == draw_seeds(3, 7)[0] and res.draw["draw_seed"] == 7
    md = results_markdown({"closed_loop": res.to_dict()})
    assert "--draw-seed 7" in md and all(str(s) in md for s in res.seeds)
    assert "| worst road | **94.00%** (grass-edge, seed 20001) |" in md
    assert "| roads with any intervention | 2 of 3 |" in md
    assert "| grass-edge | 20001 | 400 | +0.0200 (50 m) |" in md


def test_workers_drive_the_same_roads_as_one_process_and_say_where_they_left_the_lane():
    """A constant left turn leaves straight-ish roads again and again: each intervention is
    recorded more than 1 m off centre with its place on the road, the same in 2 processes as in 1."""
    kw = dict(roads=2, draw_seed=3, road_m=150.0, progress=False, announce=lambda t: None)
    one = random_roads(Constant(0.05), workers=1, **kw)
    two = random_roads(Constant(0.05), workers=2, **kw)
    assert one.per_road == two.per_road
    for r in one.per_road:
        assert r["interventions"] == len(r["events"]) > 0
        assert all(abs(e["offset_m"]) > 1.0 for e in r["events"])
        s = [e["s_m"] for e in r["events"]]
        assert s == sorted(s) and 15.0 < s[0] < 150.0
        assert r["lighting"] in ("sunny", "overcast", "dusk")
    assert one.spread["roads_with_interventions"] == 2


def test_the_command_prints_its_draw_and_a_draw_seed_repeats_it(capsys):
    """`pilotnet evaluate --closed-loop --random-roads` prints seeds above 10,000; two runs draw
    differently, and --draw-seed gives the printed seeds again."""
    from pilotnet.cli import main

    def seeds(*extra: str) -> tuple[int, list[int]]:
        args = ["evaluate", "--closed-loop", "--random-roads", "2", "--road-m", "130"]
        assert main([*args, "--workers", "1", "--quiet", *extra]) == 0
        out = capsys.readouterr().out
        m = re.search(r"random draw (\d+) .*seeds \[([\d, ]+)\]", out)
        assert m, out
        return int(m.group(1)), [int(s) for s in m.group(2).split(", ")]

    (d1, s1), (d2, s2) = seeds(), seeds()
    assert min(s1 + s2) > 10_000 and s1 != s2 and d1 != d2
    assert seeds("--draw-seed", str(d1)) == (d1, s1)


def test_draw_seed_without_random_roads_is_a_one_line_error(capsys):
    from pilotnet.cli import main

    assert main(["evaluate", "--closed-loop", "--draw-seed", "3"]) != 0
    assert "--draw-seed goes with --random-roads" in capsys.readouterr().err


def test_roads_by_name_drive_as_they_did_in_their_draw(tmp_path, capsys):
    """`--roads SCENARIO:SEED,...` drives exactly those roads: the same per-road results as the
    draw they came from, in the draw's order, and a Markdown line that repeats the command."""
    import json

    from pilotnet.cli import main

    kw = dict(road_m=150.0, progress=False)
    drawn = random_roads(Constant(0.05), roads=2, draw_seed=3, announce=lambda t: None, **kw)
    given = ",".join(f"{n}:{s}" for n, s in zip(drawn.scenarios, drawn.seeds, strict=True))
    out = tmp_path / "roads.json"
    md = tmp_path / "roads.md"
    args = ["evaluate", "--closed-loop", "--roads", given, "--road-m", "150", "--workers", "1"]
    # The shipped model, not the constant: compare it with its own draw below.
    assert main([*args, "--quiet", "--json", str(out), "--markdown", str(md)]) == 0
    res = json.loads(out.read_text())["closed_loop"]
    assert [(r["scenario"], r["seed"]) for r in res["per_road"]] == list(
        zip(drawn.scenarios, drawn.seeds, strict=True)
    )
    assert f"`--roads {given}`" in md.read_text() and "Random draw" not in md.read_text()
    pairs = list(zip(drawn.scenarios, drawn.seeds, strict=True))
    named = simdrives.named_roads(Constant(0.05), pairs, **kw)
    assert named.per_road == drawn.per_road and named.interventions == drawn.interventions > 0


@pytest.mark.parametrize(
    "spec, says",
    [
        ("nowhere:12", "'nowhere:12': expected SCENARIO:SEED"),
        ("grass-edge:-3", "'grass-edge:-3': expected SCENARIO:SEED"),
        ("grass-edge", "'grass-edge': expected SCENARIO:SEED"),
    ],
)
def test_a_bad_road_is_a_one_line_error(capsys, spec, says):
    from pilotnet.cli import main

    try:
        rc = main(["evaluate", "--closed-loop", "--roads", spec])
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc not in (0, None) and len(err) == 1 and says in err[0], err


def test_roads_with_random_roads_is_a_one_line_error(capsys):
    from pilotnet.cli import main

    assert (
        main(["evaluate", "--closed-loop", "--random-roads", "2", "--roads", "grass-edge:1"]) != 0
    )
    assert "--roads goes with --closed-loop, instead of --random-roads" in capsys.readouterr().err


def test_a_constant_model_has_no_offset_response_and_the_label_is_minus_6_over_l_squared():
    """A model that ignores the image does not steer back at all (slope 0); the driver's label
    slope is -6 / L^2 with L = 2 s of driving (hand-computed for 10 m/s: -0.015 1/m per m)."""
    import numpy as np

    from pilotnet.sim.camera import Camera
    from pilotnet.sim.road import Centreline
    from pilotnet.sim.world import Lighting, RoadStyle, World

    w = World(
        Centreline.from_curvature(np.zeros(1601), 0.25), RoadStyle(), Lighting(), speed_mps=10.0
    )
    r = simdrives.offset_response(
        Constant(0.01), w, Camera(width=96, height=54), Camera().default_roi()
    )
    assert r["offset_response"] == 0.0
    assert r["label_response"] == pytest.approx(-6 / 20.0**2)


def test_the_shipped_model_steers_back_on_a_marked_road_about_as_the_driver_does():
    """On an unseen marked road the shipped model's slope has the label's sign and size."""
    from pilotnet.model.checkpoint import SHIPPED_MODEL, load_checkpoint
    from pilotnet.sim.camera import Camera
    from pilotnet.sim.scenarios import make_world

    if not SHIPPED_MODEL.exists():
        pytest.skip("shipped model missing")
    ck = load_checkpoint(SHIPPED_MODEL)
    w = make_world("marked-lanes-cars-crosswalk", 1003, 400.0)
    r = simdrives.offset_response(ck.model, w, Camera(), ck.roi, places=3)
    assert r["label_response"] < 0
    assert 0.5 < r["offset_response"] / r["label_response"] < 2.0, r


def test_the_weakest_responses_come_first_with_their_share_of_the_label():
    roads = [
        {"scenario": "a", "seed": 1, "interventions": 0, "offset_response": -0.012, "label_response": -0.012},
        {"scenario": "b", "seed": 2, "interventions": 5, "offset_response": 0.006, "label_response": -0.012},
        {"scenario": "c", "seed": 3, "interventions": 1, "offset_response": -0.003, "label_response": -0.012},
    ]  # fmt: skip
    rows = simdrives.weakest_response(roads, n=2)
    assert [(r["seed"], r["share"]) for r in rows] == [(2, -0.5), (3, 0.25)]
    spread = road_spread([{**r, "elapsed_s": 100.0} for r in roads])
    md = "\n".join(spread_markdown({"spread": spread, "roads": 3}))
    assert "| b | 2 | None | None | +0.0060 | -0.0120 | -0.50 | 5 |" in md

"""`--ray`: the same parts as Ray tasks on a local cluster give the same tables as the local run."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from analysis_helpers import SMALL, same_table  # noqa: E402

from pilotnet.analysis import Settings, analyse, open_job  # noqa: E402

ray = pytest.importorskip(
    "ray", reason="Ray is not installed (pip install 'pilotnet-explorer[ray]')"
)


@pytest.fixture(scope="module")
def local_cluster():
    """A local Ray with two worker CPUs, started here and stopped after the tests."""
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    except Exception as e:  # a sandbox without shared memory or sockets
        pytest.skip(f"Ray does not start here: {str(e).splitlines()[0][:160]}")
    yield
    ray.shutdown()


@pytest.mark.slow
def test_a_ray_run_gives_the_local_run_s_tables_bit_for_bit(tmp_path, logs, models, local_cluster):
    settings = Settings(**SMALL)
    job, m = open_job(logs, str(models[0]), str(models[1]), settings)
    local = analyse(job, m, tmp_path / "local", workers=0)
    on_ray = analyse(job, m, tmp_path / "ray", use_ray=True)
    assert [o.rows for o in on_ray] == [23, 17, 19]
    for a, b in zip(local, on_ray, strict=True):
        assert same_table(a.table, b.table), a.log
    assert len(ray.nodes()) == 1 and ray.cluster_resources()["CPU"] == 2


@pytest.mark.slow
def test_the_command_line_runs_on_the_cluster_and_says_so(
    tmp_path, logs, models, local_cluster, capsys
):
    from pilotnet.cli import main

    out = tmp_path / "o"
    assert (
        main(
            [
                "analyse",
                "--ray",
                str(logs[0]),
                "--model",
                str(models[0]),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert "plain.parquet: 23 frames (analysed)" in capsys.readouterr().out

"""`rig annotate --executor dask`: the per-pair work on a Dask distributed cluster whose
workers read the images from the session file, giving the dataset a local run gives.

The cluster is a `distributed.LocalCluster` of 2 workers in this process
(processes=False: worker processes take seconds each to start on a loaded 2-core
machine) but talking TCP, so every job and result is serialised as it would be
between machines."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from rig.annotate import fetch, tasks
from rig.annotate.pipeline import Options, annotate
from rig.cli import main
from rig.session import SessionReader, channels

distributed = pytest.importorskip("distributed")

TIMING = ("timing", "seconds", "dataset")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        dashboard_address=None,
    ) as c:
        yield c


def _without_timing(x):
    if isinstance(x, dict):
        return {k: _without_timing(v) for k, v in x.items() if k not in TIMING}
    if isinstance(x, list):
        return [_without_timing(v) for v in x]
    return x


def test_session_images_are_the_bytes_the_reader_gives(grasp_session):
    n = 0
    path = str(grasp_session.resolve())
    for rec in SessionReader(grasp_session).records([channels.IMAGE], raw_image_data=True):
        assert rec.pos is not None
        (got,) = fetch.SessionImages(path, (rec.pos,))()
        assert got == rec.data["data"]
        n += 1
    assert n == 300
    # the light stage's features from a fetched image are those from the bytes
    feats, size = fetch.frame_features(fetch.SessionImages(path, (rec.pos,)), 640)
    ref, ref_size = tasks.frame_features(rec.data["data"], 640)
    assert size == ref_size and feats is not None and ref is not None
    assert np.array_equal(feats, ref)


def test_a_worker_that_cannot_see_the_session_says_so(grasp_session, tmp_path):
    rec = next(SessionReader(grasp_session).records([channels.IMAGE], raw_image_data=True))
    assert rec.pos is not None
    with pytest.raises(fetch.ImageFetchError, match=r"same path .*shared filesystem"):
        fetch.SessionImages(str(tmp_path / "elsewhere.mcap"), (rec.pos,))()


def test_dask_cluster_writes_the_dataset_a_local_run_writes(cluster, nine_session, nine_run):
    """Same files, byte for byte, as the inline run of the same session (apart from the
    timing fields of summary.json), with the images read by the workers from the file."""
    _, ref = nine_run
    out = ref.parent.parent / "ds_nine_dask"
    s = annotate(
        [nine_session],
        Options(out=out, executor="dask", scheduler=cluster.scheduler_address, coco=True),
    )
    assert s["timing"]["executor"] == "dask"
    files = sorted(p.relative_to(ref) for p in ref.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert len(files) > 100
    for f in files:
        if f.name == "summary.json":
            a = json.loads((out / f).read_text())
            b = json.loads((ref / f).read_text())
            assert _without_timing(a) == _without_timing(b)
        else:
            assert (out / f).read_bytes() == (ref / f).read_bytes(), f
    # the workers (in this process) read the images from the session file itself
    assert any(k[0] == str(nine_session.resolve()) for k in fetch._CHUNKS._chunks)


def test_cli_dask_options_and_errors(monkeypatch, grasp_session, tmp_path):
    def run(*args: str):
        return CliRunner().invoke(
            main, ["annotate", str(grasp_session), "--out", str(tmp_path / "ds"), *args]
        )

    r = run("--executor", "dask")
    assert r.exit_code == 2 and "--executor dask and --scheduler ADDRESS go together" in r.output
    r = run("--scheduler", "tcp://127.0.0.1:8786")
    assert r.exit_code == 2 and "go together" in r.output
    # nothing listens on port 9 of this machine: one line, no traceback
    monkeypatch.setenv("DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT", "1s")
    import dask

    dask.config.refresh()
    r = run("--executor", "dask", "--scheduler", "tcp://127.0.0.1:9", "--quiet")
    assert r.exit_code == 1, r.output
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "ds").exists()
    # without the extra installed: how to install it
    monkeypatch.setitem(sys.modules, "distributed", None)
    r = run("--executor", "dask", "--scheduler", "tcp://127.0.0.1:9", "--quiet")
    assert r.exit_code == 1 and "pip install 'rig[dask]'" in r.output


def test_the_dask_run_through_the_cli(cluster, grasp_session, grasp_run, tmp_path):
    out = tmp_path / "ds"
    r = CliRunner().invoke(
        main,
        [
            "annotate",
            str(grasp_session),
            "--out",
            str(out),
            "--executor",
            "dask",
            "--scheduler",
            cluster.scheduler_address,
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "dask workers" in r.output
    ref = grasp_run[1]
    assert (out / "manifest.csv").read_bytes() == (ref / "manifest.csv").read_bytes()
    assert cluster.scheduler_address.startswith("tcp://")

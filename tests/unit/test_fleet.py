"""The sky fit on Dask (workflows/fleet.py): the one-process answer to 1e-9, the checks."""

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("pyarrow")
distributed = pytest.importorskip("distributed")

from starcal.errors import InputError  # noqa: E402
from starcal.io.matches_parquet import read_matches_parquet, write_matches_parquet  # noqa: E402
from starcal.sky.fit import fit_from_start, model_free  # noqa: E402
from starcal.sky.simulate import simulate_sky  # noqa: E402
from starcal.workflows.fleet import fit_fleet  # noqa: E402

RES = (1024, 768)
FREE = model_free(("q1", "p1", "p2"))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fleet")
    sim = simulate_sky(2000, 10, 0.1, resolution=RES, seed=11)
    write_matches_parquet(replace(sim.matches, resolution_px=RES), folder / "m.parquet",
                          images_per_group=450)
    return folder


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster:
        with distributed.Client(cluster) as c:
            yield c


def test_same_answer_as_one_process(data, client):
    fit = fit_fleet([data], FREE, client=client, seed=1)
    assert fit.success and fit.n_partitions == 5 and fit.n_images == 2000
    R0, _ = fit.attitudes(start=True)
    R, sd = fit.attitudes()
    one = fit_from_start(read_matches_parquet(data), RES, FREE, fit.f_start, R0, check=False)
    v = np.array([one.params[n] for n in FREE])
    s = np.array([one.stderr[n] for n in FREE])
    np.testing.assert_allclose(fit.x, v, rtol=1e-9, atol=0)
    np.testing.assert_allclose([fit.stderr[n] for n in FREE], s, rtol=1e-9, atol=0)
    np.testing.assert_allclose(fit.cost, one.cost, rtol=1e-9)
    assert np.max(np.abs(R - one.details.attitudes)) < 1e-12
    # attitude stderr (rad) against the one-process arcsec (its constant to 1e-9)
    np.testing.assert_allclose(sd * 180 / np.pi * 3600, one.details.attitude_stderr_arcsec,
                               rtol=1e-8)
    assert fit.nit == one.nit
    fit.release()


def test_the_partition_cache_does_not_change_the_answer(data, client, monkeypatch):
    from starcal.workflows.partition_cache import CACHE, ENV

    hits = CACHE.hits
    cached = fit_fleet([data], FREE, client=client, seed=1)
    assert CACHE.hits > hits  # the in-process workers share this process's cache
    cached.release()
    monkeypatch.setenv(ENV, "0")
    CACHE.clear()
    hits = CACHE.hits
    read = fit_fleet([data], FREE, client=client, seed=1)
    assert CACHE.hits == hits and CACHE.used_bytes == 0
    np.testing.assert_array_equal(read.x, cached.x)
    assert read.cost == cached.cost and read.stderr == cached.stderr
    read.release()


def test_an_image_in_two_row_groups_is_refused(tmp_path, client):
    sim = simulate_sky(20, 10, 0.1, resolution=RES, seed=2)
    m = replace(sim.matches, resolution_px=RES)
    write_matches_parquet(m, tmp_path / "a.parquet")
    write_matches_parquet(m.images([3]), tmp_path / "b.parquet")
    with pytest.raises(InputError, match=r"b.parquet \(row group 0\): an image is also in .*"
                       r"a.parquet"):
        fit_fleet([tmp_path], FREE, client=client)


def test_bad_data_in_a_partition_names_the_file_and_row(tmp_path, client):
    import pyarrow as pa
    import pyarrow.parquet as pq

    sim = simulate_sky(20, 10, 0.1, resolution=RES, seed=2)
    write_matches_parquet(replace(sim.matches, resolution_px=RES), tmp_path / "a.parquet")
    t = pq.read_table(tmp_path / "a.parquet")
    y = t.column("y_px").to_numpy().copy()
    y[17] = np.inf
    pq.write_table(t.set_column(2, "y_px", pa.array(y)), tmp_path / "a.parquet")
    with pytest.raises(InputError, match=r"a.parquet, row 18: y_px is inf"):
        fit_fleet([tmp_path], FREE, client=client)


def test_no_scheduler_is_one_clear_error(data):
    with pytest.raises(InputError, match=r"--dask tcp://127.0.0.1:9: cannot reach a Dask "
                       "scheduler there"):
        fit_fleet([data], FREE, address="tcp://127.0.0.1:9", timeout_s=0.5)


def test_cli_refuses_what_dask_does_not_do(data, tmp_path, capsys):
    from starcal.cli import main

    out = tmp_path / "c.json"
    assert main(["calibrate-sky", str(data), "--dask", "tcp://127.0.0.1:9", "--model",
                 "full", "-o", str(out)]) == 2
    assert "--dask fits least squares only: add --loss linear" in capsys.readouterr().err
    assert main(["calibrate-sky", str(data), "--dask", "tcp://127.0.0.1:9", "--loss",
                 "linear", "-o", str(out)]) == 2
    assert "--dask fits one model" in capsys.readouterr().err
    # (a correction was once dropped without a word: the file had none, exit 0)
    assert main(["calibrate-sky", str(data), "--dask", "tcp://127.0.0.1:9", "--loss",
                 "linear", "--model", "full", "--correction", "spline:4x4",
                 "-o", str(out)]) == 2
    assert "--correction does not go with --dask" in capsys.readouterr().err
    assert not out.exists()


def test_a_cluster_that_dies_is_one_clear_error(tmp_path, monkeypatch):
    import starcal.workflows.fleet as fleet

    sim = simulate_sky(40, 10, 0.1, resolution=RES, seed=4)
    write_matches_parquet(replace(sim.matches, resolution_px=RES), tmp_path / "m.parquet")

    monkeypatch.setattr(fleet, "NO_WORKERS_S", 1.0)
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                       dashboard_address=":0")
    c = distributed.Client(cluster)

    def kill(line):  # after the start: every worker gone
        if line.startswith("start"):
            for w in list(cluster.workers):
                cluster.scale(0)
            cluster.sync(cluster._correct_state)

    try:
        with pytest.raises(InputError, match=r"^--dask: (no worker left on the cluster|the "
                           r"cluster failed) while evaluating"):
            fit_fleet([tmp_path], FREE, client=c, progress=kill)
    finally:
        c.close()
        cluster.close()


def test_cli_fits_on_the_cluster_and_writes_the_calibration(tmp_path, client, capsys):
    from starcal.calibration import Calibration
    from starcal.cli import main

    sim = simulate_sky(60, 12, 0.1, resolution=RES, seed=6)
    write_matches_parquet(replace(sim.matches, resolution_px=RES), tmp_path / "m.parquet",
                          images_per_group=25)
    out = tmp_path / "c.json"
    address = client.scheduler.address
    assert main(["calibrate-sky", str(tmp_path / "m.parquet"), "--dask", address, "--loss",
                 "linear", "--model", "q1", "--seed", "3", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "60 images, 720 stars in 3 partitions" in text and "Not done with --dask" in text
    cal = Calibration.load(out)
    fit = fit_fleet([tmp_path], model_free(("q1",)), client=client, seed=3)
    for n in ("f", "u0", "v0", "q1"):
        assert cal.parameters[n] == pytest.approx(fit.parameters[n], rel=1e-12)
        assert cal.stderr[n] == pytest.approx(fit.stderr[n], rel=1e-12)
    assert cal.fit["n_points"] == 720 and cal.extra["distributed"]["partitions"] == 3

"""Parquet matches: the CSV's columns and checks, one file, several, a folder; row groups of
whole images."""

from dataclasses import replace

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from starcal.errors import InputError  # noqa: E402
from starcal.io.matches_csv import format_matches_csv, parse_matches_csv  # noqa: E402
from starcal.io.matches_parquet import (partitions, read_matches_parquet,  # noqa: E402
                                        read_partition, write_matches_parquet)
from starcal.sky.simulate import simulate_sky  # noqa: E402


@pytest.fixture(scope="module")
def matches():
    sim = simulate_sky(30, 8, 0.1, resolution=(640, 480), seed=5)
    return replace(sim.matches, resolution_px=(640, 480))


def test_same_matches_as_the_csv(matches, tmp_path):
    write_matches_parquet(matches, tmp_path / "a.parquet", images_per_group=7)
    got = read_matches_parquet(tmp_path / "a.parquet")
    csv = parse_matches_csv(format_matches_csv(matches))
    assert got.names == csv.names and np.array_equal(got.image, csv.image)
    assert np.array_equal(got.x, matches.x) and np.array_equal(got.y, matches.y)
    np.testing.assert_allclose(got.ra, matches.ra, rtol=1e-15, atol=0)
    assert got.resolution_px == (640, 480)
    # 30 images by 7 a group: 5 row groups of whole images, each read alone as the whole file
    parts = partitions([tmp_path])
    assert len(parts) == 5
    p = read_partition(*parts[1])
    assert p.names == got.names[7:14] and np.array_equal(p.x, got.x[got.image >= 7][:len(p)])
    fast = read_partition(*parts[1], check=False)
    assert np.array_equal(fast.image, p.image) and np.array_equal(fast.ra, p.ra)


def test_many_files_and_folders(matches, tmp_path):
    (tmp_path / "d").mkdir()
    write_matches_parquet(matches.images(range(15)), tmp_path / "d" / "1.parquet")
    write_matches_parquet(matches.images(range(15, 30)), tmp_path / "d" / "2.parquet")
    got = read_matches_parquet(tmp_path / "d")
    assert got.n_images == 30 and len(got) == len(matches)
    assert got.row_label(len(got) - 1).endswith(f"2.parquet, row {len(got) // 2}")


def _bad(matches, tmp_path, change):
    write_matches_parquet(matches, tmp_path / "ok.parquet")
    t = change(pq.read_table(tmp_path / "ok.parquet"))
    pq.write_table(t, tmp_path / "bad.parquet")
    with pytest.raises(InputError) as e:
        read_matches_parquet(tmp_path / "bad.parquet")
    return str(e.value)


def test_bad_input_names_the_file_and_the_column_or_row(matches, tmp_path):
    def nan(t):
        x = t.column("x_px").to_numpy().copy()
        x[4] = np.nan
        return t.set_column(t.column_names.index("x_px"), "x_px", pa.array(x))

    assert _bad(matches, tmp_path, nan).endswith("bad.parquet, row 5: x_px is nan")
    msg = _bad(matches, tmp_path, lambda t: t.drop(["dec_deg"]))
    assert "bad.parquet: no column dec_deg" in msg
    msg = _bad(matches, tmp_path, lambda t: t.set_column(
        1, "x_px", pa.array(t.column("x_px").to_numpy().astype(str))))
    assert msg.endswith("bad.parquet: column x_px holds string, expected numbers")

    def far(t):
        d = t.column("dec_deg").to_numpy().copy()
        d[2] = 95.0
        return t.set_column(t.column_names.index("dec_deg"), "dec_deg", pa.array(d))

    assert "bad.parquet, row 3: dec_deg 95 is outside [-90, 90] deg" in _bad(matches, tmp_path,
                                                                             far)


def test_cli_reads_parquet_and_simulate_sky_writes_it(tmp_path):
    from starcal.cli import main

    out = tmp_path / "m.parquet"
    assert main(["simulate-sky", "--images", "6", "--stars", "12", "--seed", "1",
                 "-o", str(out)]) == 0
    m = read_matches_parquet(out)
    assert m.n_images == 6 and len(m) == 72
    cal = tmp_path / "c.json"
    assert main(["calibrate-sky", str(out), "--model", "q1", "--loss", "linear", "--seed", "1",
                 "-o", str(cal)]) == 0
    assert cal.exists()


def test_simulate_sky_writes_parquet_and_truth_all_or_none(tmp_path, monkeypatch, capsys):
    # A failure writing the truth (here the disk full at its rename) leaves no Parquet behind.
    import errno
    import os

    from starcal.cli import main

    real = os.replace

    def full_for_json(src, dst):
        if str(dst).endswith(".json"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", full_for_json)
    code = main(["simulate-sky", "--images", "4", "--stars", "8", "--seed", "1",
                 "-o", str(tmp_path / "m.parquet"), "--truth", str(tmp_path / "t.json")])
    err = capsys.readouterr().err
    assert code == 2 and "No space left" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(os, "replace", real)
    assert main(["simulate-sky", "--images", "4", "--stars", "8", "--seed", "1",
                 "-o", str(tmp_path / "m.parquet"), "--truth", str(tmp_path / "t.json")]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.parquet", "t.json"]
    assert read_matches_parquet(tmp_path / "m.parquet").n_images == 4


def test_times_as_the_csv_reader_takes_them(matches, tmp_path):
    from starcal.io.matches_csv import _image_times

    K = matches.n_images
    times = tuple(f"2021-03-{1 + k % 28:02d}T20:47:{k % 60:02d}.000000" for k in range(K))
    m = replace(matches, time_utc=times)
    write_matches_parquet(m, tmp_path / "t.parquet", images_per_group=7)
    assert read_matches_parquet(tmp_path / "t.parquet").time_utc == times
    t = pq.read_table(tmp_path / "t.parquet")
    cells = t.column("time_utc").to_pylist()
    cells[3] = cells[3].replace("Z", "+00:00")  # the same time written otherwise: the same
    pq.write_table(t.set_column(t.schema.get_field_index("time_utc"), "time_utc",
                                pa.array(cells)), tmp_path / "t.parquet")
    assert read_matches_parquet(tmp_path / "t.parquet").time_utc == times
    for bad in ("2021-03-09T20:47:59Z", "", "2021-13-01T00:00:00"):  # differs; none; no date
        c = list(cells)
        c[12] = bad
        pq.write_table(t.set_column(t.schema.get_field_index("time_utc"), "time_utc",
                                    pa.array(c)), tmp_path / "t.parquet")
        with pytest.raises(InputError) as want:
            _image_times(c, m.image, list(m.names),
                         lambda i: f"{tmp_path / 't.parquet'}, row {i + 1}")
        with pytest.raises(InputError) as got:
            read_matches_parquet(tmp_path / "t.parquet")
        assert str(got.value) == str(want.value)

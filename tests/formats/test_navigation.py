import numpy as np
import pandas as pd
import pytest

from reefcensus.crs import WGS84, lonlat_to_world, parse_crs, transformer
from reefcensus.errors import InputError
from reefcensus.formats.navigation import Origin, iter_navigation, read_navigation
from reefcensus.survey.navigation import (
    interpolate_poses,
    interpolate_poses_streamed,
    navigation_to_world,
)

UTM = parse_crs("EPSG:32755")
LAT0, LON0 = -14.688, 145.448

ACFR15 = """% stereo pose estimates
% pose id, time, lat, lon, X, Y, Z, roll, pitch, yaw, left, right, alt, radius, crossover
ORIGIN_LATITUDE  -14.688
ORIGIN_LONGITUDE 145.448
0 1500000000.0 -14.688 145.448 0.0 0.0 10.0 0.01 -0.02 0.5 L0.tif R0.tif 2.1 1.5 0
1 1500000001.0 -14.68791 145.448 10.0 0.0 10.5 0.0 0.0 0.6 L1.tif R1.tif 2.0 1.5 0
2 1500000002.0 -14.68782 145.448 20.0 0.0 11.0 0.0 0.0 0.7 L2.tif R2.tif 1.9 1.5 1
"""

ACFR13 = """%
ORIGIN_LATITUDE  -14.688
ORIGIN_LONGITUDE 145.448
0 1500000000.0 0.0 0.0 10.0 0.0 0.0 0.0 L0.tif R0.tif 2.0 1.5 0
1 1500000001.0 3.0 4.0 10.0 0.0 0.0 0.0 L1.tif R1.tif 2.0 1.5 0
"""

OPLAB_HEADER = (
    "relative_path,northing [m],easting [m],depth [m],roll [deg],pitch [deg],heading [deg],"
    "altitude [m],timestamp [s],latitude [deg],longitude [deg]\n"
)


def test_acfr_15_columns(write):
    r = read_navigation(write("stereo_pose_est.data", ACFR15))
    assert r.format == "acfr-stereo-pose" and r.meta["columns"] == 15
    assert r.meta["origin"] == Origin(latitude=-14.688, longitude=145.448)
    assert len(r.table) == 3 and len(r.rejected) == 0
    assert r.table["image"].tolist() == ["L0.tif", "L1.tif", "L2.tif"]
    assert r.table["heading"].tolist() == [0.5, 0.6, 0.7]  # radians, kept as given
    assert r.meta["attitude_convention"] == "acfr-camera-xyz"


def test_acfr_13_columns_origin_to_world(write):
    r = read_navigation(write("old.data", ACFR13))
    assert r.meta["columns"] == 13
    world = navigation_to_world(r.table, UTM, origin=r.meta["origin"])
    x0, y0 = lonlat_to_world(LON0, LAT0, UTM)
    # sample 0 sits on the origin; sample 1 is 3 m north and 4 m east of it: 5 m away,
    # up to the UTM scale factor here (k ~ 0.99995) and rotated by the grid convergence
    assert world["x"][0] == pytest.approx(float(x0), abs=1e-6)
    assert world["y"][0] == pytest.approx(float(y0), abs=1e-6)
    d = np.hypot(world["x"][1] - world["x"][0], world["y"][1] - world["y"][0])
    assert d == pytest.approx(5.0, abs=2e-3)
    assert world["z"].tolist() == [-10.0, -10.0]  # depth 10 m -> z = -10


def test_local_frame_is_identity_for_its_own_origin(write):
    from reefcensus.crs import local_crs

    r = read_navigation(write("old.data", ACFR13))
    frame = local_crs(LAT0, LON0)
    world = navigation_to_world(r.table, frame, origin=r.meta["origin"])
    np.testing.assert_allclose(world["x"], [0.0, 4.0], atol=1e-6)  # east
    np.testing.assert_allclose(world["y"], [0.0, 3.0], atol=1e-6)  # north


def test_oplab_degrees_to_radians(write):
    p = write(
        "nav.csv",
        OPLAB_HEADER
        + "img0.png,1.0,2.0,10.0,1.0,-2.0,90.0,2.5,1600000000.0,-14.688,145.448\n"
        + "img1.png,2.0,2.0,10.0,0.0,0.0,180.0,,1600000001.0,-14.688,145.448\n",
    )
    r = read_navigation(p)
    assert r.format == "oplab"
    np.testing.assert_allclose(r.table["heading"], np.deg2rad([90.0, 180.0]))
    np.testing.assert_allclose(r.table["roll"], np.deg2rad([1.0, 0.0]))
    assert np.isnan(r.table["altitude"][1])  # empty altitude is allowed, not invented
    assert r.table["image"].tolist() == ["img0.png", "img1.png"]


def test_oplab_rejects_bad_rows_with_line_numbers(write):
    p = write(
        "nav.csv",
        OPLAB_HEADER
        + "img0.png,1.0,2.0,10.0,1.0,-2.0,90.0,2.5,1600000000.0,-14.688,145.448\n"
        + "img1.png,abc,2.0,10.0,0.0,0.0,180.0,2,1600000001.0,-14.688,145.448\n"
        + "img2.png,1.0,2.0,nan,0.0,0.0,180.0,2,1600000002.0,-14.688,145.448\n"
        + ",1.0,2.0,10,0.0,0.0,180.0,2,1600000003.0,-14.688,145.448\n"
        + "img4.png,1.0,2.0,10,0.0,0.0,180.0,2,1600000004.0,-14.688\n",
    )
    r = read_navigation(p)
    assert len(r.table) == 1
    rej = r.rejected.set_index("line")
    assert rej.loc[3, "field"] == "northing [m]" and "abc" in rej.loc[3, "reason"]
    assert rej.loc[4, "field"] == "depth [m]"
    assert rej.loc[5, "field"] == "relative_path"
    assert "10 cells" in rej.loc[6, "reason"]
    assert len(r.table) + len(r.rejected) == 5  # nothing lost


def test_csv_mapping_radians_and_elevation(write):
    p = write(
        "nav.csv",
        "t,E,N,elev,r,p,h\n1000.0,5.0,6.0,-20.0,0.0,0.0,1.5\n1001.0,5.5,6.0,-20.1,0.0,0.0,1.6\n",
    )
    r = read_navigation(
        p,
        "csv",
        columns={
            "timestamp": "t",
            "x": "E",
            "y": "N",
            "elevation": "elev",
            "roll": "r",
            "pitch": "p",
            "heading": "h",
        },
        angles="radians",
    )
    world = navigation_to_world(r.table, UTM)
    assert world["x"].tolist() == [5.0, 5.5] and world["y"].tolist() == [6.0, 6.0]
    assert world["z"].tolist() == [-20.0, -20.1]
    assert world["heading"].tolist() == [1.5, 1.6]


def test_csv_iso_times_and_latlon(write):
    p = write(
        "nav.csv",
        "timestamp,latitude,longitude,depth,roll,pitch,heading\n"
        "2024-03-01T00:00:00Z,-14.688,145.448,5,0,0,0\n"
        "2024-03-01T00:00:01.5Z,-14.6881,145.448,5,0,0,0\n",
    )
    r = read_navigation(p, "csv", time_format="iso8601")
    assert r.table["timestamp"].tolist() == [1709251200.0, 1709251201.5]
    world = navigation_to_world(r.table, UTM)
    x, y = transformer(WGS84, UTM).transform(145.448, -14.688)
    assert world["x"][0] == pytest.approx(x) and world["y"][0] == pytest.approx(y)
    # heading 0 (true north) becomes the grid bearing of true north (convergence)
    assert np.angle(np.exp(1j * world["heading"][0])) == pytest.approx(-0.00687, abs=1e-4)


def _nav(headings_deg, times=(0.0, 10.0)):
    return pd.DataFrame(
        {
            "timestamp": list(times),
            "x": [0.0, 10.0],
            "y": [0.0, -20.0],
            "z": [-5.0, -7.0],
            "roll": [0.0, 0.0],
            "pitch": [0.0, 0.0],
            "heading": np.deg2rad(headings_deg),
            "altitude": [2.0, 3.0],
        }
    )


def test_interpolation_linear_and_slerp():
    poses = interpolate_poses(_nav([350.0, 10.0]), np.array([0.0, 5.0, 10.0]))
    assert poses["x"].tolist() == [0.0, 5.0, 10.0]
    assert poses["y"].tolist() == [0.0, -10.0, -20.0]
    assert poses["altitude"].tolist() == [2.0, 2.5, 3.0]
    # slerp goes the short way: 350 -> 10 passes through north, not south
    mid = np.rad2deg(poses["heading"][1])
    assert min(mid, 360 - mid) == pytest.approx(0.0, abs=1e-9)


def test_interpolation_outside_span_is_an_error():
    with pytest.raises(InputError, match="outside the navigation span"):
        interpolate_poses(_nav([0.0, 0.0]), np.array([11.0]), source="nav.csv")


def test_extrapolation_when_asked():
    poses = interpolate_poses(_nav([0.0, 0.0]), np.array([-5.0, 15.0]), extrapolate=True)
    assert poses["x"].tolist() == [-5.0, 15.0]
    assert poses["y"].tolist() == [10.0, -30.0]


# --------------------------------------------------------------------------- piece by piece
VEHICLE_HEADER = (
    "timestamp,northing [m],easting [m],depth [m],roll [deg],pitch [deg],heading [deg],"
    "altitude [m],latitude [deg],longitude [deg]\n"
)


def _vehicle_rows(n: int, bad: dict[int, str]) -> str:
    """n rows at 1 Hz (northing = 2 t, heading = t degrees); row i replaced by bad[i]."""
    rows = []
    for i in range(n):
        rows.append(
            bad.get(i, f"{1600000000 + i},{2.0 * i},0,10,0,0,{float(i % 360)},2,-14.688,145.448")
        )
    return VEHICLE_HEADER + "\n".join(rows) + "\n"


def test_navigation_read_in_pieces_is_the_whole_file_read_at_once(write, monkeypatch):
    from reefcensus.formats import tables

    bad = {
        10: "1600000010,abc,0,10,0,0,10,2,-14.688,145.448",  # line 12
        55: '"1600000055",110,0,10,0,0,55,2,-14.688,145.448',  # quoted: the csv module path
        120: "1600000120,240,0,10",  # line 122: too few cells
        199: "1600000199,398,0,10,0,0,199,0,-14.688,145.448",  # altitude 0: no bottom lock
    }
    p = write("auv_ekf.csv", _vehicle_rows(200, bad))
    whole = read_navigation(p)
    assert whole.format == "oplab-vehicle" and len(whole.table) == 198
    monkeypatch.setattr(tables, "CHUNK_BYTES", 300)  # about five rows a piece
    pieces = list(iter_navigation(p))
    assert len(pieces) > 30
    pieced = read_navigation(p)
    pd.testing.assert_frame_equal(pieced.table, whole.table)
    # the same rejections, on the file's own lines
    key = ["line", "field", "reason"]
    assert sorted(map(tuple, pieced.rejected[key].astype(str).to_numpy())) == sorted(
        map(tuple, whole.rejected[key].astype(str).to_numpy())
    )
    rej = pieced.rejected.set_index("line")
    assert rej.loc[12, "field"] == "northing [m]" and "abc" in rej.loc[12, "reason"]
    assert "4 cells" in rej.loc[122, "reason"]
    assert pieced.table["northing"].iloc[-1] == 398.0
    assert pieced.table["altitude_status"].iloc[-1] == "no_bottom_lock"


def test_time_order_is_checked_across_pieces(write, monkeypatch):
    from reefcensus.formats import tables

    # row 150 (line 152) repeats the time of row 149: far from the first piece
    rows = _vehicle_rows(200, {150: "1600000149,300,0,10,0,0,150,2,-14.688,145.448"})
    monkeypatch.setattr(tables, "CHUNK_BYTES", 300)
    with pytest.raises(InputError, match=r"line 152.*repeats 1600000149\.0 on line 151"):
        read_navigation(write("auv_ekf.csv", rows))


def test_streamed_interpolation_equals_interpolation_over_the_whole_table():
    rng = np.random.default_rng(4)
    n = 500
    t = np.cumsum(rng.uniform(0.1, 1.0, n))
    nav = pd.DataFrame(
        {
            "timestamp": t,
            "x": rng.normal(0, 5, n),
            "y": rng.normal(0, 5, n),
            "z": -10 + rng.normal(0, 1, n),
            "roll": rng.normal(0, 0.1, n),
            "pitch": rng.normal(0, 0.1, n),
            "heading": rng.uniform(0, 2 * np.pi, n),
            "altitude": 2 + rng.normal(0, 0.1, n),
        }
    )
    times = np.concatenate([rng.uniform(t[0], t[-1], 300), t[[0, 7, 8, 99, 100, -1]]])
    pieces = [nav.iloc[a:b] for a, b in ((0, 1), (1, 8), (8, 100), (100, 101), (101, n))]
    poses, placed, span = interpolate_poses_streamed(pieces, times)
    assert placed.all() and span == (t[0], t[-1])
    pd.testing.assert_frame_equal(poses, interpolate_poses(nav, times), rtol=0, atol=1e-12)
    # outside the span: unplaced, or extrapolated from the end samples as over the whole table
    outside = np.array([t[0] - 3.0, t[-1] + 2.0, 0.5 * (t[0] + t[1])])
    poses, placed, _ = interpolate_poses_streamed(pieces, outside)
    assert placed.tolist() == [False, False, True] and poses["x"].iloc[:2].isna().all()
    poses, placed, _ = interpolate_poses_streamed(pieces, outside, extrapolate=True)
    assert placed.all()
    expected = interpolate_poses(nav, outside, extrapolate=True)
    pd.testing.assert_frame_equal(poses, expected, rtol=0, atol=1e-12)

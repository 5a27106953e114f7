import geopandas as gpd
import numpy as np
import pandas as pd
import pyogrio
import pytest
from pyproj import Transformer

from reefcensus.crs import parse_crs
from reefcensus.report.writers import write_darwin_core, write_geopackage, write_parquet

UTM = parse_crs("EPSG:32755")


def individuals():
    return pd.DataFrame(
        {
            "individual_id": [1, 2],
            "label": ["Panulirus cygnus", "Panulirus cygnus"],
            "x": [332891.0, 332900.0],
            "y": [8375608.0, 8375610.0],
            "z": [-10.0, -11.5],
            "t_first": [1700000000.0, 1700000100.0],
            "n_detections": [3, 1],
            "image_ids": [["a", "b", "c"], ["d"]],
        }
    )


def test_geopackage_layers_keep_crs_and_points(tmp_path):
    p = tmp_path / "out.gpkg"
    write_geopackage(individuals(), p, "individuals", UTM)
    write_geopackage(individuals().iloc[:1], p, "first", UTM)
    assert sorted(pyogrio.list_layers(p)[:, 0]) == ["first", "individuals"]
    back = gpd.read_file(p, layer="individuals")
    assert back.crs.to_epsg() == 32755
    np.testing.assert_allclose(back.geometry.x, [332891.0, 332900.0])
    assert back["image_ids"][0] == '["a", "b", "c"]'


def test_parquet_round_trip(tmp_path):
    df = individuals().drop(columns="image_ids")
    back = pd.read_parquet(write_parquet(df, tmp_path / "t.parquet"))
    pd.testing.assert_frame_equal(back, df)


def test_darwin_core_occurrences(tmp_path):
    out = pd.read_csv(write_darwin_core(individuals(), tmp_path / "occ.csv", UTM))
    lon, lat = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True).transform(332891.0, 8375608.0)
    assert out["basisOfRecord"].unique().tolist() == ["MachineObservation"]
    assert out["decimalLatitude"][0] == pytest.approx(lat, abs=1e-8)
    assert out["decimalLongitude"][0] == pytest.approx(lon, abs=1e-8)
    assert out["individualCount"].tolist() == [1, 1]
    assert out["minimumDepthInMeters"].tolist() == [10.0, 11.5]
    assert out["eventDate"][0] == "2023-11-14T22:13:20Z"
    assert out["associatedMedia"][0] == "a | b | c"
    assert out["identificationVerificationStatus"][0] == "unverified"

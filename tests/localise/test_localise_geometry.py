"""Hand-computed geometry for the camera model, ray casting, localisers and views."""

import cv2
import numpy as np
import pandas as pd
import pytest
import rasterio
import trimesh
from rasterio.transform import from_origin

from reefcensus.crs import parse_crs
from reefcensus.localise import (
    camera_poses,
    compare_conventions,
    localise_images,
    localise_mosaic,
    make_raycaster,
    pixel_to_ray,
    project,
    repeat_view_spread,
    views_of_points,
)
from reefcensus.localise.camera import distort_normalised, undistort_normalised
from reefcensus.survey.survey import IMAGE_COLUMNS, Survey
from reefcensus.types import Camera

K = [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
STRONG = [-0.35, 0.15, 0.001, -0.0015, -0.03]  # strong barrel distortion


def camera(dist=(0, 0, 0, 0, 0), **kw):
    return Camera(camera_id="c", width=640, height=480, K=K, distortion=dist, **kw)


def plane(z=0.0, half=50.0, slope=(0.0, 0.0)):
    v = np.array([[-half, -half], [half, -half], [half, half], [-half, half]], dtype=float)
    zz = z + slope[0] * v[:, 0] + slope[1] * v[:, 1]
    return trimesh.Trimesh(np.column_stack([v, zz]), [[0, 1, 2], [0, 2, 3]], process=False)


def images(*rows):
    cols = IMAGE_COLUMNS
    return pd.DataFrame([dict(zip(cols, r, strict=True)) for r in rows], columns=cols)


def det(image_id, uv):
    uv = np.atleast_2d(uv)
    return pd.DataFrame(
        {
            "detection_id": np.arange(len(uv)),
            "image_id": image_id,
            "u": uv[:, 0],
            "v": uv[:, 1],
            "source": "image",
        }
    )


def img(name="i0", x=0.0, y=0.0, z=2.0, roll=0.0, pitch=0.0, heading=0.0, alt=2.0):
    return (name, f"{name}.png", 0.0, "c", x, y, z, roll, pitch, heading, alt)


# --------------------------------------------------------------------------- camera model
def test_distortion_round_trip_at_corners_and_everywhere():
    cam = camera(STRONG)
    u, v = np.meshgrid(np.linspace(-0.5, 639.5, 65), np.linspace(-0.5, 479.5, 49))
    uv = np.column_stack([u.ravel(), v.ravel()])
    rays = pixel_to_ray(cam, uv)
    back, front, _ = project(cam, np.eye(3), np.zeros(3), rays)
    assert front.all()
    assert np.abs(back - uv).max() < 1e-6


def test_undistort_beats_opencv_default_and_matches_it_when_converged():
    uv = np.array([[-0.5, -0.5], [639.5, 479.5], [0.0, 240.0], [320.0, 0.0]])
    xy = undistort_normalised(
        np.column_stack([(uv[:, 0] - 319.5) / 500, (uv[:, 1] - 239.5) / 500]), STRONG
    )
    ours = np.abs(distort_normalised(xy, STRONG) * 500 + [319.5, 239.5] - uv).max()
    default = cv2.undistortPoints(uv[None], np.array(K), np.array(STRONG)).reshape(-1, 2)
    theirs = np.abs(distort_normalised(default, STRONG) * 500 + [319.5, 239.5] - uv).max()
    assert ours < 1e-9 < 1e-3 < theirs  # OpenCV's 5 iterations leave a visible error here
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-15)
    tight = cv2.undistortPoints(uv[None], np.array(K), np.array(STRONG), None, None, None, crit)
    np.testing.assert_allclose(xy, tight.reshape(-1, 2), atol=1e-8)


def test_project_matches_opencv():
    cam = camera(STRONG)
    rng = np.random.default_rng(3)
    pts = np.column_stack(
        [rng.uniform(-1, 1, 50), rng.uniform(-0.8, 0.8, 50), rng.uniform(1.5, 3, 50)]
    )
    ours, front, _ = project(cam, np.eye(3), np.zeros(3), pts)
    theirs, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.array(K), np.array(STRONG))
    assert front.all()
    np.testing.assert_allclose(ours, theirs[:, 0], atol=1e-9)


def test_project_flags_behind_and_outside():
    cam = camera()
    _, front, inside = project(cam, np.eye(3), np.zeros(3), [[0, 0, 1], [0, 0, -1], [10, 0, 1]])
    assert front.tolist() == [True, False, True]
    assert inside.tolist() == [True, False, False]


# --------------------------------------------------------------------------- poses
def test_nadir_camera_principal_point_hits_straight_below():
    loc = localise_images(
        det("i0", [319.5, 239.5]), images(img(x=3.0, y=-4.0, z=2.0)), {"c": camera()}, mesh=plane()
    )
    row = loc.iloc[0]
    assert row.status == "hit"
    np.testing.assert_allclose([row.x, row.y, row.z], [3.0, -4.0, 0.0], atol=1e-12)
    assert row.range_m == pytest.approx(2.0)


def test_pitched_camera_hits_where_trigonometry_says():
    pitch = np.deg2rad(30)  # nose up: the downward camera looks forward (north) of nadir
    loc = localise_images(
        det("i0", [319.5, 239.5]), images(img(pitch=pitch)), {"c": camera()}, mesh=plane()
    )
    assert loc.y[0] == pytest.approx(2.0 * np.tan(pitch), abs=1e-12)
    assert loc.x[0] == pytest.approx(0.0, abs=1e-12)
    assert loc.range_m[0] == pytest.approx(2.0 / np.cos(pitch))


def test_heading_90_turns_image_up_to_east():
    top = [319.5, 0.0]  # image top points to the bow
    north = localise_images(det("i0", top), images(img()), {"c": camera()}, mesh=plane())
    east = localise_images(
        det("i0", top), images(img(heading=np.pi / 2)), {"c": camera()}, mesh=plane()
    )
    d = 2.0 * 239.5 / 500
    np.testing.assert_allclose([north.x[0], north.y[0]], [0.0, d], atol=1e-12)
    np.testing.assert_allclose([east.x[0], east.y[0]], [d, 0.0], atol=1e-12)


def test_lever_arm_moves_the_ray_origin():
    cam = camera(t_body_from_camera=[0.5, 0.0, 0.0])  # 0.5 m forward of the body origin
    loc = localise_images(
        det("i0", [319.5, 239.5]), images(img(heading=np.pi / 2)), {"c": cam}, mesh=plane()
    )
    np.testing.assert_allclose([loc.x[0], loc.y[0]], [0.5, 0.0], atol=1e-12)


def test_pixel_world_pixel_round_trip_on_a_tilted_plane():
    cam = camera(STRONG)
    ims = images(img(z=3.0, roll=0.05, pitch=-0.1, heading=1.0))
    u, v = np.meshgrid(np.linspace(0, 639, 9), np.linspace(0, 479, 7))
    uv = np.column_stack([u.ravel(), v.ravel()])
    loc = localise_images(det("i0", uv), ims, {"c": cam}, mesh=plane(slope=(0.2, -0.1)))
    assert (loc.status == "hit").all()
    R, c = camera_poses(ims, {"c": cam})
    back, _, inside = project(cam, R[0], c[0], loc[["x", "y", "z"]].to_numpy())
    assert inside.all() and np.abs(back - uv).max() < 1e-6


# --------------------------------------------------------------------------- ray casting
@pytest.mark.parametrize("backend", ["embree", "numpy"])
def test_tilted_plane_analytic_hit(backend):
    rc = make_raycaster(plane(slope=(0.2, 0.1)), backend)
    o = np.array([[1.0, 2.0, 10.0], [0.0, 0.0, 5.0]])
    d = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0]])
    h = rc.first_hit(o, d)
    np.testing.assert_allclose(h.point[0], [1.0, 2.0, 0.4], atol=1e-9)
    # second ray: z = 5 - s = 0.2 s  ->  s = 5 / 1.2
    s = 5 / 1.2
    np.testing.assert_allclose(h.point[1], [s, 0.0, 0.2 * s], atol=1e-9)
    assert h.t[1] == pytest.approx(s * np.sqrt(2), abs=1e-9)
    np.testing.assert_allclose(h.barycentric.sum(axis=1), 1.0)


@pytest.mark.parametrize("backend", ["embree", "numpy"])
def test_box_first_face_and_misses(backend):
    box = trimesh.creation.box(extents=[2, 2, 2])  # centred at the origin
    box.vertices += [332891.0, 8375608.0, -10.0]  # UTM magnitudes: float32 would lose ~0.5 m
    rc = make_raycaster(box, backend)
    o = np.array([[332891.3, 8375608.0 - 5.0, -9.7], [332891.3, 8375608.0 - 5.0, 0.0]])
    d = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    h = rc.first_hit(o, d)
    np.testing.assert_allclose(h.point[0], [332891.3, 8375607.0, -9.7], atol=1e-7)
    assert h.t[0] == pytest.approx(4.0, abs=1e-7)
    assert h.triangle_id[1] == -1 and np.isnan(h.t[1])


def test_embree_and_numpy_agree_on_a_height_field(real_data):
    mesh = trimesh.load(real_data / "mcap_coral_colony.ply", process=False)
    rng = np.random.default_rng(0)
    lo, hi = mesh.bounds
    o = np.column_stack(
        [rng.uniform(lo[0], hi[0], 300), rng.uniform(lo[1], hi[1], 300), np.full(300, hi[2] + 1)]
    )
    d = np.column_stack([rng.normal(0, 0.2, 300), rng.normal(0, 0.2, 300), -np.ones(300)])
    a = make_raycaster(mesh, "embree").first_hit(o, d)
    b = make_raycaster(mesh, "numpy").first_hit(o, d)
    assert a.hit.sum() > 30
    np.testing.assert_array_equal(a.hit, b.hit)
    np.testing.assert_allclose(a.point[a.hit], b.point[b.hit], atol=1e-6)


# --------------------------------------------------------------------------- statuses
def test_miss_and_no_pose_are_reported_not_dropped():
    d = pd.concat([det("i0", [319.5, 239.5]), det("ghost", [1.0, 1.0])], ignore_index=True)
    d["detection_id"] = [10, 11]
    tilted_up = images(img(pitch=np.pi))  # camera looks at the sky
    loc = localise_images(d, tilted_up, {"c": camera()}, mesh=plane())
    assert loc.status.tolist() == ["miss", "no_pose"]
    assert loc.detection_id.tolist() == [10, 11]


def test_flat_seafloor_fallback():
    loc = localise_images(
        det("i0", [319.5, 239.5]), images(img(z=-8.0, alt=2.0)), {"c": camera()}, flat_seafloor=True
    )
    np.testing.assert_allclose([loc.x[0], loc.y[0], loc.z[0]], [0.0, 0.0, -10.0])


# --------------------------------------------------------------------------- mosaic
def test_mosaic_pixels_through_the_transform_and_bilinear_dem(tmp_path):
    crs = "EPSG:32755"
    mosaic, dem = tmp_path / "m.tif", tmp_path / "d.tif"
    rgb = np.full((3, 40, 60), 100, dtype="uint8")
    rgb[:, 30:, 50:] = 0  # a nodata corner
    with rasterio.open(
        mosaic,
        "w",
        driver="GTiff",
        width=60,
        height=40,
        count=3,
        dtype="uint8",
        crs=crs,
        transform=from_origin(1000.0, 2000.0, 0.1, 0.1),
        nodata=0,
    ) as ds:
        ds.write(rgb)
    cx = 1000.0 + (np.arange(30) + 0.5) * 0.2  # DEM cell centres, 0.2 m cells
    cy = 2000.0 - (np.arange(20) + 0.5) * 0.2
    gx, gy = np.meshgrid(cx, cy)
    with rasterio.open(
        dem,
        "w",
        driver="GTiff",
        width=30,
        height=20,
        count=1,
        dtype="float64",
        crs=crs,
        transform=from_origin(1000.0, 2000.0, 0.2, 0.2),
    ) as ds:
        ds.write((0.5 * (gx - 1000) - 0.25 * (2000 - gy) - 10.0)[None])
    d = pd.DataFrame(
        {
            "detection_id": [0, 1, 2, 3],
            "u": [0.0, 10.3, 100.0, 55.0],
            "v": [0.0, 7.6, 5.0, 35.0],
            "source": "mosaic",
            "image_id": "mosaic",
        }
    )
    loc = localise_mosaic(d, mosaic, dem)
    assert loc.status.tolist() == ["hit", "hit", "outside", "outside"]
    np.testing.assert_allclose([loc.x[0], loc.y[0]], [1000.05, 1999.95])  # pixel centre
    x1, y1 = 1000.0 + 10.8 * 0.1, 2000.0 - 8.1 * 0.1
    np.testing.assert_allclose([loc.x[1], loc.y[1]], [x1, y1])
    # the DEM is a plane, so bilinear interpolation is exact between cell centres
    assert loc.z[1] == pytest.approx(0.5 * (x1 - 1000) - 0.25 * (2000 - y1) - 10.0, abs=1e-12)


# --------------------------------------------------------------------------- views
def ledge_world():
    """Seafloor at z = 0 and a ledge (a roof at z = 0.5 over x in [-1, 1], y in [-1, 1])."""
    floor = plane()
    roof = trimesh.Trimesh(
        [[-1, -1, 0.5], [1, -1, 0.5], [1, 1, 0.5], [-1, 1, 0.5]],
        [[0, 1, 2], [0, 2, 3]],
        process=False,
    )
    return trimesh.util.concatenate([floor, roof])


def test_point_under_a_ledge_is_not_seen():
    rc = make_raycaster(ledge_world())
    ims = images(img("above", x=0.0, y=0.0, z=3.0), img("beside", x=3.0, y=0.0, z=3.0))
    views = views_of_points([[0.0, 0.0, 0.0], [3.0, 0.5, 0.0]], ims, {"c": camera()}, raycaster=rc)
    seen = {(p, i) for p, i in zip(views.point_id, views.image_id, strict=True)}
    assert (0, "above") not in seen and (0, "beside") not in seen  # hidden by the roof
    assert (1, "beside") in seen  # (outside the "above" image: its footprint is 3.8 m wide)
    no_mesh = views_of_points([[0.0, 0.0, 0.0]], ims, {"c": camera()})
    assert "above" in set(no_mesh.image_id)  # without the occlusion test it would count


def test_views_match_brute_force_projection():
    rng = np.random.default_rng(5)
    ims = images(
        *(
            img(f"i{k}", x=x, y=y, z=2.0, heading=h)
            for k, (x, y, h) in enumerate(
                zip(
                    rng.uniform(-5, 5, 40),
                    rng.uniform(-5, 5, 40),
                    rng.uniform(0, 6.28, 40),
                    strict=True,
                )
            )
        )
    )
    pts = np.column_stack([rng.uniform(-5, 5, 30), rng.uniform(-5, 5, 30), np.zeros(30)])
    views = views_of_points(pts, ims, {"c": camera()}, raycaster=make_raycaster(plane()))
    R, c = camera_poses(ims, {"c": camera()})
    expected = set()
    for k in range(len(ims)):
        _, _, ok = project(camera(), R[k], c[k], pts)
        expected |= {(p, ims.image_id[k]) for p in np.flatnonzero(ok)}
    assert set(zip(views.point_id, views.image_id, strict=True)) == expected
    assert len(expected) > 20


# --------------------------------------------------------------------------- conventions
def test_consistency_check_picks_the_true_convention(tmp_path):
    """Targets on a plane seen from images with real attitude; detections made under
    zyx-body; the comparison must rank zyx-body first with ~zero spread."""
    rng = np.random.default_rng(11)
    targets = np.column_stack([rng.uniform(-3, 3, 8), rng.uniform(-3, 3, 8), np.zeros(8)])
    ims = images(
        *(
            img(
                f"i{k}",
                x=rng.uniform(-2, 2),
                y=rng.uniform(-2, 2),
                z=2.5,
                roll=rng.normal(0, 0.15),
                pitch=rng.normal(0, 0.15),
                heading=rng.uniform(0, 2 * np.pi),
            )
            for k in range(30)
        )
    )
    cams = {"c": camera(STRONG)}
    views = views_of_points(targets, ims, cams)
    d = pd.DataFrame(
        {
            "detection_id": np.arange(len(views)),
            "image_id": views.image_id,
            "u": views.u,
            "v": views.v,
            "source": "image",
            "target": views.point_id,
        }
    )
    mesh_path = tmp_path / "plane.ply"
    plane().export(mesh_path)
    survey = Survey(
        name="t",
        config_path=None,
        crs=parse_crs(32755),
        cameras=cams,
        images=ims,
        rejected=pd.DataFrame(),
        mesh_path=mesh_path,
    )
    table = compare_conventions(d, survey, group="target")
    assert table.convention[0] == "zyx-body"
    assert table.mean_spread_m[0] < 1e-9
    assert (table.mean_spread_m[1:] > 0.01).all()
    loc = localise_images(d, ims, cams, mesh=plane()).assign(target=d.target)
    spread = repeat_view_spread(loc, "target")
    np.testing.assert_allclose(spread[["x", "y", "z"]], targets[spread.target], atol=1e-9)


@pytest.mark.long  # ray casting on a dask cluster: make test-long
def test_dask_run_is_identical_to_serial(tmp_path, real_data):
    """Ray casting on two local dask workers gives exactly the serial table."""
    from reefcensus.localise.parallel import chunks_by_image, localise_images_dask

    mesh_path = real_data / "mcap_coral_colony.ply"
    mesh = trimesh.load(mesh_path, process=False)
    lo, hi = mesh.bounds
    rng = np.random.default_rng(2)
    ims = images(
        *(
            img(
                f"i{k}",
                x=rng.uniform(lo[0], hi[0]),
                y=rng.uniform(lo[1], hi[1]),
                z=hi[2] + 0.5,
                heading=rng.uniform(0, 6.28),
            )
            for k in range(12)
        )
    )
    n = 600
    d = pd.DataFrame(
        {
            "detection_id": np.arange(n),
            "image_id": rng.choice(ims.image_id, n),
            "u": rng.uniform(0, 639, n),
            "v": rng.uniform(0, 479, n),
        }
    )
    d.loc[5, "image_id"] = "missing"
    parts = chunks_by_image(d, 100)
    assert sorted(np.concatenate(parts)) == list(range(n))  # every row once
    assert all(
        d.image_id[p].isin(d.image_id[q]).sum() == 0
        for i, p in enumerate(parts)
        for q in parts[i + 1 :]
    )  # images not split
    serial = localise_images(d, ims, {"c": camera()}, mesh=mesh)
    parallel = localise_images_dask(
        d, ims, {"c": camera()}, mesh_path=mesh_path, workers=2, chunk_size=100
    )
    pd.testing.assert_frame_equal(parallel, serial)
    assert (serial.status == "hit").sum() > 50 and serial.status[5] == "no_pose"


def test_pixel_reprojection_error_and_view_counts():
    from reefcensus.localise.views import pixel_reprojection_errors, view_counts

    rng = np.random.default_rng(4)
    targets = np.column_stack([rng.uniform(-2, 2, 5), rng.uniform(-2, 2, 5), np.zeros(5)])
    ims = images(
        *(
            img(
                f"i{k}",
                x=rng.uniform(-1, 1),
                y=rng.uniform(-1, 1),
                z=2.5,
                heading=rng.uniform(0, 6.28),
            )
            for k in range(10)
        )
    )
    cams = {"c": camera()}
    views = views_of_points(targets, ims, cams)
    counts = view_counts(views)
    assert (
        counts["per_point"]["n_views"].sum() == len(views) == counts["per_image"]["n_points"].sum()
    )
    d = pd.DataFrame(
        {
            "detection_id": np.arange(len(views)),
            "image_id": views.image_id,
            "u": views.u,
            "v": views.v,
            "target": views.point_id,
        }
    )
    d.loc[0, "u"] += 3.0  # one detection clicked 3 px off
    loc = localise_images(d, ims, cams, mesh=plane())
    err = pixel_reprojection_errors(d, loc, ims, cams, group="target")
    assert err.error_px[0] > 1.0
    same_target = err.target == err.target[0]
    assert err.error_px[~same_target].max() < 1e-6  # untouched targets reproject exactly


def test_compiled_undistortion_is_the_numpy_newton_to_the_last_bit():
    from reefcensus.localise.camera import (
        distort_normalised,
        undistort_normalised,
        undistort_normalised_numpy,
    )

    rng = np.random.default_rng(7)
    xy = np.column_stack([rng.uniform(-0.6, 0.6, 2000), rng.uniform(-0.45, 0.45, 2000)])
    k = np.array([-0.28, 0.09, 0.0012, -0.0007, 0.01])
    d = distort_normalised(xy, k)
    fast, ref = undistort_normalised(d, k), undistort_normalised_numpy(d, k)
    np.testing.assert_array_equal(fast, ref)
    np.testing.assert_allclose(fast, xy, atol=1e-13)
